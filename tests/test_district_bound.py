"""The district LP bound (planner.district.bound): tile duals, their assembly, its validity.

Known answers by hand, a property test against the brute-force optimum of the untiled cover
with an independent dual-feasibility check, and a small district (tests/district_sites.py)
against the untiled planner.
"""

from __future__ import annotations

import itertools
import tempfile
from pathlib import Path

import district_sites
import numpy as np
import pytest
import scipy.sparse as sp
from district_sites import CRS, write_row
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import box

from planner.district import DistrictOptions, plan_district
from planner.district.bound import (
    TileDuals,
    check_lp_bound,
    district_bound,
    lp_bound,
    tile_duals,
    touchers,
)
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.site.model import load_site

WALL_M = 10.0

# An instance: per candidate a list of intervals (wall, t0, t1); walls are [0, WALL_M].
Instance = list[list[tuple[int, float, float]]]


def _tile(owned: set[int], rows: list[int], cands: Instance) -> TileDuals:
    """A tile as planner.district.task builds it: pieces cut at the rows' interval ends on the
    owned walls, the cover of the rows, the touch data of every candidate seeing an owned wall
    (``ij`` = (candidate id, 0))."""
    pw, p0, p1 = _pieces_of(owned, rows, cands)
    cover = sp.csr_matrix(
        [[any(ww == w and aa <= a and b <= bb for ww, aa, bb in cands[r])
          for w, a, b in zip(pw, p0, p1, strict=True)] for r in rows],
        shape=(len(rows), len(pw)), dtype=bool,
    )  # fmt: skip
    local = [c for c in range(len(cands)) if any(w in owned for w, _, _ in cands[c])]
    iv = [(i, w, a, b) for i, c in enumerate(local) for w, a, b in cands[c] if w in owned]
    v, iw, i0, i1 = (np.array(x) for x in zip(*iv, strict=True))
    pieces = (np.arange(len(pw)), np.array(pw, np.int64), np.array(p0), np.array(p1))
    ij = np.stack([np.array(local), np.zeros(len(local), np.int64)], axis=1)
    return tile_duals(cover, pieces, (v.astype(np.int64), iw.astype(np.int64), i0, i1), ij)


def test_border_candidate_is_paid_once_by_hand():
    """Tile A owns walls 0 and 2, tile B wall 1. Candidate 0 (on the border) scans walls 0 and
    1 wholly; 1 scans wall 0 and 2 wall 1 wholly; 3 scans [2, 8] of wall 0 (dominated by 0:
    not a row of A); 4 scans wall 2. Tile LPs: A has y = 1 on wall 0 and on wall 2 (LP 2), B
    y = 1 on wall 1 (LP 1): the naive sum 3 exceeds the optimum 2 ({0, 4}). Loads: candidate 0
    touches wall 0 (A) and wall 1 (B): 2; 1, 2 and 3 touch one unit piece each: 1; 4: 1. The
    wall-0 and wall-1 pieces are scaled by 1/2, wall 2 keeps 1: Σ y' = 2 = the optimum."""
    full = WALL_M
    cands: Instance = [
        [(0, 0.0, full), (1, 0.0, full)],
        [(0, 0.0, full)],
        [(1, 0.0, full)],
        [(0, 2.0, 8.0)],
        [(2, 0.0, full)],
    ]
    a = _tile({0, 2}, [0, 1, 4], cands)
    b = _tile({1}, [0, 2], cands)
    assert a.lp_value == pytest.approx(2.0) and b.lp_value == pytest.approx(1.0)
    assert sorted(a.ij[:, 0].tolist()) == [0, 1, 3, 4]  # the dominated 3 is a toucher too
    lp = lp_bound([a, b], reoptimise=False)
    assert lp.naive == pytest.approx(3.0)  # the unscaled sum over-counts candidate 0
    by_cand = dict(zip(lp.ij[:, 0].tolist(), lp.load.tolist(), strict=True))
    assert by_cand == pytest.approx({0: 2.0, 1: 1.0, 2: 1.0, 3: 1.0, 4: 1.0})
    assert sorted(lp.y.tolist()) == pytest.approx([0.5, 0.5, 1.0])
    assert lp.value == pytest.approx(2.0) and lp.bound == 2
    assert check_lp_bound(lp) == pytest.approx(1.0)
    # step 7: max y_a1 + y_a2 + y_b1 with y_a1 + y_b1 <= 1 (candidate 0) is 2 as well
    assert lp_bound([a, b]).value == pytest.approx(2.0)
    regions = [box(0, 0, 10, 10), box(5, 0, 15, 10)]  # overlapping: the disjoint bound is 2
    db = district_bound(regions, [2.0, 1.0], [a, b])
    assert (db.bound, db.method, db.disjoint_bound) == (2, "lp-duals", 2)


def test_touchers_known_answer():
    # pieces: group 0 = wall 0 [0, 4] and wall 1 [0, 1]; group 1 = wall 0 [4, 10]
    pieces = (np.array([0, 0, 1]), np.array([0, 1, 0]), np.array([0.0, 0.0, 4.0]),
              np.array([4.0, 1.0, 10.0]))  # fmt: skip
    iv = (np.array([0, 1, 2, 3]), np.array([0, 0, 1, 0]), np.array([3.0, 4.0, 1.0, 0.0]),
          np.array([5.0, 10.0, 2.0, 4.0]))  # fmt: skip
    g, v = touchers(pieces, iv)
    # 0 overlaps both; 1 starts where group 0 ends: only group 1; 2 starts at wall 1's piece
    # end: nothing; 3 is group 0's wall-0 piece exactly
    assert list(zip(g.tolist(), v.tolist(), strict=True)) == [(0, 0), (0, 3), (1, 0), (1, 1)]


def _optimum(cands: Instance) -> int:
    """Fewest candidates whose intervals cover every point some candidate scans (brute force
    over subsets, on the atomic pieces of all candidates' interval ends)."""
    cuts: dict[int, set[float]] = {}
    for c in cands:
        for w, a, b in c:
            cuts.setdefault(w, {0.0, WALL_M}).update((a, b))
    atoms = []
    for w, cs in cuts.items():
        for a, b in itertools.pairwise(sorted(cs)):
            who = {i for i, c in enumerate(cands) for ww, aa, bb in c
                   if ww == w and aa <= a and b <= bb}  # fmt: skip
            if who:
                atoms.append(who)
    for k in range(len(cands) + 1):
        for s in itertools.combinations(range(len(cands)), k):
            if all(set(s) & who for who in atoms):
                return k
    raise AssertionError("unreachable: all candidates cover everything scanned")


@st.composite
def instances(draw):
    """Walls owned by up to 3 tiles, random candidates, and *mixed* candidates: on each wall a
    shrunk copy of some random candidate's interval there, so a mixed candidate can be
    dominated in two tiles by two different candidates (each tile then drops it as a row)."""
    n_walls = draw(st.integers(1, 4))
    owner = [draw(st.integers(0, 2)) for _ in range(n_walls)]
    ends = st.integers(0, 20).map(lambda v: v / 2)  # half metres: exact in floats and ticks

    def interval(w):
        a, b = sorted(draw(st.tuples(ends, ends).filter(lambda t: t[0] != t[1])))
        return (w, a, b)

    n_base = draw(st.integers(1, 6))
    cands: Instance = [
        [interval(draw(st.integers(0, n_walls - 1))) for _ in range(draw(st.integers(1, 3)))]
        for _ in range(n_base)
    ]
    for _ in range(draw(st.integers(0, 3))):
        sub = []
        for w in range(n_walls):
            src = [iv for c in cands[:n_base] for iv in c if iv[0] == w]
            if not src or not draw(st.booleans()):
                continue
            _, a, b = src[draw(st.integers(0, len(src) - 1))]
            lo = draw(st.integers(0, int(2 * (b - a)) - 1)) / 2
            hi = draw(st.integers(int(2 * (a + lo)) + 1, int(2 * b))) / 2
            sub.append((w, a + lo, hi))
        if sub:
            cands.append(sub)
    return owner, cands


def _rows(owned: set[int], cands: Instance) -> list[int]:
    """The tile's rows: candidates seeing an owned wall that no other one dominates there
    (each owned interval inside one of the other's; equal sets: the lower index stays)."""
    seen = [c for c in range(len(cands)) if any(w in owned for w, _, _ in cands[c])]

    def inside(p: int, q: int) -> bool:
        return all(any(w == ww and aa <= a and b <= bb for ww, aa, bb in cands[q])
                   for w, a, b in cands[p] if w in owned)  # fmt: skip

    return [
        p
        for p in seen
        if not any(q != p and inside(p, q) and (not inside(q, p) or q < p) for q in seen)
    ]


@settings(max_examples=120, deadline=None)
@given(instances())
def test_assembled_bound_never_exceeds_the_untiled_optimum(inst):
    owner, cands = inst
    tiles = []
    for t in sorted(set(owner)):
        owned = {w for w, o in enumerate(owner) if o == t}
        rows = _rows(owned, cands)
        if rows:
            tiles.append((owned, rows, _tile(owned, rows, cands)))
    optimum = _optimum(cands)
    scaled = lp_bound([d for *_, d in tiles], reoptimise=False)
    lp = lp_bound([d for *_, d in tiles])
    assert scaled.bound <= lp.bound <= optimum
    assert lp.value >= scaled.value - 1e-9
    for sol in (scaled, lp):
        _check_independently(tiles, cands, sol)
    assert scaled.value <= scaled.naive + 1e-9


def _check_independently(tiles, cands: Instance, lp) -> None:
    """Every candidate's row sum of the assembled duals over the kept pieces it overlaps is at
    most 1, from the pieces' geometry re-derived here (floats, no ticks, no touch pairs)."""
    offset = 0
    sums = np.zeros(len(cands))
    for owned, rows, d in tiles:
        pw, p0, p1 = _pieces_of(owned, rows, cands)
        for i, g in enumerate(d.group.tolist()):
            for c, ivs in enumerate(cands):
                if any(w == pw[g] and min(b, p1[g]) - max(a, p0[g]) > 0 for w, a, b in ivs):
                    sums[c] += lp.y[offset + i]
        offset += len(d.y)
    assert sums.max(initial=0.0) <= 1 + 1e-9
    assert check_lp_bound(lp) <= 1 + 1e-9


def _pieces_of(owned: set[int], rows: list[int], cands: Instance):
    """A tile's target pieces: the owned walls cut at the rows' interval ends, those some row
    scans wholly (wall, t0, t1 lists)."""
    pw, p0, p1 = [], [], []
    for w in sorted(owned):
        cuts = {0.0, WALL_M}
        for r in rows:
            cuts |= {t for ww, a, b in cands[r] if ww == w for t in (a, b)}
        for a, b in itertools.pairwise(sorted(cuts)):
            if any(ww == w and aa <= a and b <= bb for r in rows for ww, aa, bb in cands[r]):
                pw.append(w), p0.append(a), p1.append(b)
    return pw, p0, p1


def test_missing_duals_add_nothing():
    assert lp_bound([None, TileDuals.empty()]).bound == 0


# --- a small district against the untiled planner ------------------------------------------

PLAIN = PlanParameters(grid_step_m=2.0, max_range_m=30.0, min_overlap_m=0.0, connectivity=False)


@pytest.fixture(scope="module")
def row():
    d = Path(tempfile.mkdtemp())
    return load_site(write_row(d / "row.geojson"), crs=CRS, max_range_m=PLAIN.max_range_m)


client = district_sites.client  # shared fixture (tests/district_sites.py)


@pytest.mark.parametrize("tile_m", [60.0, 100.0])
def test_district_lp_bound_between_the_disjoint_bound_and_the_optimum(row, client, tile_m):
    untiled = make_plan(row, PLAIN, route=False, time_limit_s=30).plan["solver"]
    assert untiled["status"] == "optimal"  # 8 standpoints (tests/test_district.py)
    opts = DistrictOptions(tiles=tile_m, route=False, use_cache=False, time_limit_s=30,
                           seam_windows=False)  # fmt: skip
    s = plan_district(row, PLAIN, opts, client=client)["solver"]
    assert s["disjoint_bound"] <= s["lp_bound"] <= untiled["objective"]
    assert s["bound"] == max(s["disjoint_bound"], s["lp_bound"])
    assert s["lp_bound"] > s["disjoint_bound"]  # 6 vs 4 at both sizes (measured)
    assert all(t["lp_value"] is not None and t["dual_bytes"] > 0 for t in s["tiles"])
