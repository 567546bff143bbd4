"""Sliver tolerance ``min_gap_m``: the cover model's exempt runs and the independent check."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import SAMPLES
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.cli.main import main
from planner.coverage.pieces import Coverage
from planner.coverage.slivers import exempt_pieces, required_groups
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.plan.evaluate import sliver_stretches
from planner.site.model import load_site
from planner.site.walls import Segments


def fake_coverage(walls: list[list[float]], unobservable: set[tuple[int, int]] = frozenset()):
    """A Coverage with only the piece fields set: ``walls[w]`` lists piece lengths along wall w
    (every piece a target; ``(w, k)`` in ``unobservable`` is scanned by nobody reachable)."""
    pw, p0, p1, reach = [], [], [], []
    for w, lengths in enumerate(walls):
        t = np.r_[0.0, np.cumsum(lengths)]
        for k in range(len(lengths)):
            pw.append(w)
            p0.append(t[k])
            p1.append(t[k + 1])
            reach.append((w, k) not in unobservable)
    p = len(pw)
    return Coverage(
        xy=np.zeros((1, 2)), reachable=np.ones(1, bool), candidate=np.zeros(1, np.int64),
        visibility=None, piece_wall=np.array(pw, np.int64), piece_t0=np.array(p0),
        piece_t1=np.array(p1), piece_count=np.ones(p, np.int64),
        piece_group=np.arange(p, dtype=np.int64), piece_reachable=np.array(reach),
        piece_target=np.ones(p, bool), scan=sp.csr_matrix(np.ones((1, p), bool)),
        group_length_m=np.array(p1) - np.array(p0), group_target_length_m=np.array(p1) - p0,
    )  # fmt: skip


def chain(lengths_per_wall: list[float], joined: bool) -> Segments:
    """Walls along x, end to end (joined) or 1 m apart."""
    x = 0.0
    starts, ends = [], []
    for length in lengths_per_wall:
        starts.append([x, 0.0])
        ends.append([x + length, 0.0])
        x += length + (0.0 if joined else 1.0)
    return Segments(np.array(starts), np.array(ends))


def test_a_lone_short_piece_is_exempt_two_adjacent_ones_that_add_up_are_not():
    cov = fake_coverage([[1.0, 0.03, 1.0], [1.0, 0.03, 0.03, 1.0], [1.0, 0.02, 0.02, 1.0]])
    ex = exempt_pieces(cov, 0.05, walls=chain([2.03, 2.06, 2.04], joined=False))
    # wall 0: the 3 cm piece; wall 1: 3 + 3 = 6 cm >= 5 cm, neither; wall 2: 2 + 2 = 4 cm, both
    assert ex.tolist() == [False, True, False] + [False] * 4 + [False, True, True, False]
    assert not exempt_pieces(cov, 0.0).any()  # 0 = exact
    assert required_groups(cov, 0.05, walls=chain([2.03, 2.06, 2.04], joined=False)).tolist() == [
        not e for e in ex.tolist()
    ]


def test_runs_continue_around_a_corner_and_stop_at_unobservable_wall():
    cov = fake_coverage([[1.0, 0.03], [0.03, 1.0]])
    assert not exempt_pieces(cov, 0.05, walls=chain([1.03, 1.03], joined=True)).any()
    assert exempt_pieces(cov, 0.05, walls=chain([1.03, 1.03], joined=False)).tolist() == [
        False, True, True, False,
    ]  # fmt: skip
    assert not exempt_pieces(cov, 0.05).any()  # no walls given: wall ends are never exempt
    cov2 = fake_coverage([[1.0, 0.03, 0.01, 0.03, 1.0]], unobservable={(0, 2)})
    assert exempt_pieces(cov2, 0.05, walls=chain([2.07], joined=False)).tolist() == [
        False, True, False, True, False,
    ]  # fmt: skip


def test_evaluation_chains_uncovered_intervals_into_maximal_stretches():
    # two 3 cm intervals meeting at a corner: one 6 cm stretch, not a sliver; a lone 4 cm one is
    p0 = np.array([[0.0, 0.0], [0.03, 0.0], [5.0, 5.0]])
    p1 = np.array([[0.03, 0.0], [0.03, 0.03], [5.04, 5.0]])
    sliver, count = sliver_stretches(p0, p1, np.array([0.03, 0.03, 0.04]), 0.05)
    assert sliver.tolist() == [False, False, True] and count == 1
    sliver, count = sliver_stretches(p0, p1, np.array([0.03, 0.03, 0.04]), 0.07)
    assert sliver.all() and count == 2
    assert sliver_stretches(p0, p1, np.array([0.03, 0.03, 0.04]), 0.0)[1] == 0


@pytest.fixture(scope="module")
def square():
    return load_site(SAMPLES / "square.geojson")


def test_plan_with_min_gap_leaves_only_short_stretches_and_lists_them(square):
    params = PlanParameters(connectivity=False)
    exact = make_plan(square, params.replace(min_gap_m=0.0), route=False)
    loose = make_plan(square, params, route=False)
    assert exact.plan["coverage"]["ignored_slivers"]["count"] == 0
    assert exact.plan["coverage"]["uncovered"] == []
    assert exact.plan["parameters"]["min_gap_m"] == 0.0
    assert loose.plan["parameters"]["min_gap_m"] == 0.05
    assert loose.plan["parameters"]["walk_model"] == "free"
    assert loose.plan["solver"]["objective"] <= exact.plan["solver"]["objective"]
    ev = loose.evaluation
    assert ev.uncovered_length_m == 0.0
    seg = ev.slivers
    lengths = np.hypot(*(seg[:, 2:] - seg[:, :2]).T)
    assert np.all(lengths < 0.05)
    cov = loose.plan["coverage"]
    assert cov["ignored_slivers"]["count"] == ev.sliver_count
    assert cov["ignored_slivers"]["length_m"] == pytest.approx(lengths.sum(), abs=1e-4)
    assert cov["coverage_pct_ignoring_slivers"] == pytest.approx(100.0, abs=1e-6)
    assert cov["coverage_pct"] <= 100.0


def test_check_reports_coverage_with_and_without_slivers(tmp_path, capsys, square):
    plan = make_plan(square, PlanParameters(connectivity=False), route=False).plan
    f = tmp_path / "plan.json"
    f.write_text(json.dumps(plan))
    out = tmp_path / "report.json"
    assert main(["check", str(SAMPLES / "square.geojson"), str(f), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ignoring slivers" in text
    rep = json.loads(out.read_text())
    assert (
        "ignored_slivers" in rep["coverage"] and "coverage_pct_ignoring_slivers" in rep["coverage"]
    )
    # with --min-gap-m 0 the same slivers count as uncovered
    assert main(["check", str(SAMPLES / "square.geojson"), str(f), "--min-gap-m", "0",
                 "--out", str(out)]) == 0  # fmt: skip
    rep0 = json.loads(out.read_text())
    assert rep0["coverage"]["ignored_slivers"]["count"] == 0
    assert len(rep0["coverage"]["uncovered"]) >= rep["coverage"]["ignored_slivers"]["count"]


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.lists(st.sampled_from([0.01, 0.02, 0.03, 0.04, 0.3, 1.0]), min_size=1, max_size=8),
        min_size=1,
        max_size=4,
    ),
    st.booleans(),
    st.sampled_from([0.02, 0.05, 0.07]),
)
def test_leaving_every_exempt_piece_uncovered_only_makes_short_stretches(walls, joined, gap):
    """Worst case for the rule: a plan that covers exactly the required pieces. The stretches
    it leaves, measured by the evaluation's own chaining (from coordinates), are all slivers."""
    cov = fake_coverage(walls)
    segs = chain([sum(w) for w in walls], joined=joined)
    ex = exempt_pieces(cov, gap, walls=segs)
    # uncovered intervals: maximal runs of exempt pieces per wall, as coordinates
    direction = segs.direction
    p0, p1, length = [], [], []
    k = 0
    for w, lengths in enumerate(walls):
        t = np.r_[0.0, np.cumsum(lengths)]
        run = None
        for j in range(len(lengths) + 1):
            if j < len(lengths) and ex[k + j]:
                run = j if run is None else run
            elif run is not None:
                p0.append(segs.start[w] + direction[w] * t[run])
                p1.append(segs.start[w] + direction[w] * t[j])
                length.append(t[j] - t[run])
                run = None
        k += len(lengths)
    if length:
        sliver, _ = sliver_stretches(np.array(p0), np.array(p1), np.array(length), gap)
        assert sliver.all()
    # and a plain "drop every short piece" rule would break it whenever short pieces touch
    short = cov.piece_length_m < gap
    assert not (ex & ~short).any()


def test_new_parameters_are_validated_and_round_trip():
    from planner.errors import ParameterError

    with pytest.raises(ParameterError, match="min_gap_m must be >= 0"):
        PlanParameters(min_gap_m=-0.01)
    with pytest.raises(ParameterError, match="walk_model must be one of free, grid"):
        PlanParameters(walk_model="diagonal")
    p = PlanParameters(min_gap_m=0.0, walk_model="grid")
    assert PlanParameters.from_json(json.loads(json.dumps(p.to_json()))) == p
    assert {"min_gap_m": 0.05, "walk_model": "free"}.items() <= PlanParameters().to_json().items()
