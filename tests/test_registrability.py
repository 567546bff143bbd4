"""Geometric registrability (planner/coverage/registrability.py): known answers, a brute-force
reference, and the planning consequence on the square and campus samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.coverage.overlap import pairwise_overlap
from planner.coverage.registrability import pair_geometry, registrable_overlap
from planner.coverage.visibility import Visibility
from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.site.walls import Walls


def _walls(segments: list[tuple[float, float, float, float]]) -> Walls:
    s = np.array([[a, b] for a, b, _, _ in segments], float)
    e = np.array([[c, d] for _, _, c, d in segments], float)
    v = (e - s) / np.hypot(*(e - s).T)[:, None]
    n = np.stack([v[:, 1], -v[:, 0]], axis=1)
    k = len(segments)
    return Walls(s, e, n, np.ones(k, bool), np.full(k, 10.0), np.zeros(k, np.int64))


def _vis(rows: list[tuple[int, int, float, float]], n_viewers: int) -> Visibility:
    rows = sorted(rows)
    v = np.array([r[0] for r in rows], np.int64)
    ptr = np.zeros(n_viewers + 1, np.int64)
    np.cumsum(np.bincount(v, minlength=n_viewers), out=ptr[1:])
    return Visibility(
        v,
        np.array([r[1] for r in rows], np.int64),
        np.array([r[2] for r in rows], float),
        np.array([r[3] for r in rows], float),
        ptr,
    )


def test_one_straight_facade_fixes_no_slide_along_it() -> None:
    walls = _walls([(0, 0, 100, 0)])
    vis = _vis([(0, 0, 0.0, 60.0), (1, 0, 10.0, 70.0)], 2)
    g = pair_geometry(vis, walls, max_range_m=50.0)
    assert g.shared_m == pytest.approx([50.0])
    assert g.translation_m == pytest.approx([0.0], abs=1e-9)  # (4): slide along x is free
    assert abs(g.weak_direction[0, 0]) == pytest.approx(1.0)
    # (5)-(6): one straight piece turns about its centre with S = l^3 / 12.
    assert g.rotation_m == pytest.approx([50.0**3 / 12 / 25.0**2])


def test_two_perpendicular_walls_fix_both_slides() -> None:
    walls = _walls([(0, 0, 15, 0), (15, 0, 15, 15)])
    vis = _vis([(0, 0, 0.0, 15.0), (0, 1, 0.0, 15.0), (1, 0, 0.0, 15.0), (1, 1, 0.0, 15.0)], 2)
    g = pair_geometry(vis, walls, max_range_m=50.0)
    assert g.shared_m == pytest.approx([30.0])
    assert g.translation_m == pytest.approx([15.0])  # N = diag(15, 15)


def _brute(walls: Walls, vis: Visibility, a: int, b: int, r: float) -> tuple[float, float]:
    """Sample the shared pieces at 1 mm and build H of eq. (1) numerically."""
    h = np.zeros((3, 3))
    for w in range(len(walls)):
        ia = [(x, y) for v, ww, x, y in zip(vis.viewer, vis.wall, vis.t0, vis.t1, strict=True)
              if v == a and ww == w]  # fmt: skip
        ib = [(x, y) for v, ww, x, y in zip(vis.viewer, vis.wall, vis.t0, vis.t1, strict=True)
              if v == b and ww == w]  # fmt: skip
        for x0, x1 in ia:
            for y0, y1 in ib:
                lo, hi = max(x0, y0), min(x1, y1)
                if hi <= lo:
                    continue
                s = np.arange(lo, hi, 1e-3) + 5e-4
                p = walls.start[w] - walls.start.mean(axis=0) + walls.direction[w] * s[:, None]
                n = walls.normal[w]
                jac = np.stack([np.full(len(s), n[0]), np.full(len(s), n[1]),
                                p[:, 0] * n[1] - p[:, 1] * n[0]], axis=1)  # fmt: skip
                h += jac.T @ jac * 1e-3
    lam_t = float(np.linalg.eigvalsh(h[:2, :2])[0])
    schur = h[2, 2] - h[2, :2] @ np.linalg.pinv(h[:2, :2], rcond=1e-9) @ h[:2, 2]
    return lam_t, float(schur) / (r / 2) ** 2


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 1), st.integers(0, 2), st.floats(0, 9), st.floats(0.5, 6)),
        min_size=2,
        max_size=8,
    )
)
def test_pair_geometry_matches_a_sampled_reference(raw) -> None:  # type: ignore[no-untyped-def]
    walls = _walls([(0, 0, 20, 0), (20, 0, 26, 12), (-3, 5, -3, 25)])
    rows = []
    for v, w, t0, ln in raw:  # intervals of one viewer on one wall must not overlap
        if not any(r[0] == v and r[1] == w and t0 < r[3] and r[2] < t0 + ln for r in rows):
            rows.append((v, w, t0, t0 + ln))
    vis = _vis(rows, 2)
    g = pair_geometry(vis, walls, max_range_m=30.0)
    ov = pairwise_overlap(vis).toarray()
    if len(g.a) == 0:
        assert ov[0, 1] == 0
        return
    lam_t, lam_r = _brute(walls, vis, 0, 1, 30.0)
    assert g.shared_m[0] == pytest.approx(ov[0, 1], abs=1e-9)
    assert g.translation_m[0] == pytest.approx(lam_t, abs=2e-3 * max(1.0, g.shared_m[0]))
    assert g.rotation_m[0] == pytest.approx(lam_r, rel=2e-3, abs=1e-3)


def test_registrable_overlap_drops_only_unconstrained_pairs() -> None:
    walls = _walls([(0, 0, 100, 0), (100, 0, 100, 30)])
    # 0-1 share 50 m of one facade; 1-2 share 25 m + 25 m around the corner
    vis = _vis(
        [(0, 0, 0.0, 60.0), (1, 0, 10.0, 100.0), (1, 1, 0.0, 25.0), (2, 0, 75.0, 100.0),
         (2, 1, 0.0, 30.0)],
        3,
    )  # fmt: skip
    ov = pairwise_overlap(vis)
    geo = registrable_overlap(
        ov, vis, walls, registrability="geometry", min_constraint_m=2.0, max_range_m=50.0
    ).toarray()
    assert geo[0, 1] == 0 and geo[1, 0] == 0  # one facade: dropped
    assert geo[1, 2] == pytest.approx(50.0)  # two directions: kept
    np.testing.assert_allclose(np.diag(geo), np.diag(ov.toarray()))
    same = registrable_overlap(
        ov, vis, walls, registrability="length", min_constraint_m=2.0, max_range_m=50.0
    )
    assert same is ov
    with pytest.raises(ParameterError, match="registrability"):
        registrable_overlap(ov, vis, walls, registrability="x", min_constraint_m=1, max_range_m=1)


def test_parameters_validate_registrability() -> None:
    p = PlanParameters(registrability="geometry", min_constraint_m=3)
    assert p.to_json()["registrability"] == "geometry" and p.min_constraint_m == 3.0
    assert PlanParameters.from_json({}).registrability == "length"
    with pytest.raises(ParameterError, match="registrability"):
        PlanParameters(registrability="area")
    with pytest.raises(ParameterError, match="min_constraint_m"):
        PlanParameters(min_constraint_m=-1)
    assert math.isfinite(PlanParameters().min_constraint_m)


def test_single_facade_plan_is_not_registrable_under_geometry(samples) -> None:  # type: ignore[no-untyped-def]
    """The square's 3-standpoint plan at min_overlap_m 15 links its standpoints only through one
    straight facade each; re-checked under ``geometry`` it has no edge, and planning under
    ``geometry`` says the site cannot be linked (and how to relax it)."""
    from planner.coverage.visibility import compute_visibility
    from planner.pipeline import make_plan, prepare
    from planner.plan.evaluate import evaluate_standpoints
    from planner.site.model import load_site

    site = load_site(samples / "square.geojson")
    length = PlanParameters(min_overlap_m=15.0)
    plan = make_plan(site, length, time_limit_s=30, route=False).plan
    xy = np.array([[s["x"], s["y"]] for s in plan["standpoints"]])
    assert len(xy) == 3 and len(plan["overlap_edges"]) == 2
    geometry = length.replace(registrability="geometry", min_constraint_m=2.0)
    prep = prepare(site, geometry)
    ev = evaluate_standpoints(site, geometry, prep.coverage, xy)
    assert len(ev.edges) == 0 and not ev.connected  # one facade each: not registrable
    g = pair_geometry(compute_visibility(site, xy, length), site.walls, max_range_m=50.0)
    assert np.all(g.translation_m[g.shared_m >= 15.0] < 1e-6)
    # A lone box: every link between standpoints at different corners shares one facade only
    # (no candidate sees three walls of a convex building), so no registrable network exists.
    planned = make_plan(site, geometry, time_limit_s=30, route=False).plan
    assert planned["solver"]["status"] == "infeasible" and planned["standpoints"] == []
    assert planned["parameters"]["registrability"] == "geometry"
    assert "min-constraint-m" in planned["solver"]["message"]


def test_geometry_refuses_the_sliding_campus_plan(samples) -> None:  # type: ignore[no-untyped-def]
    """The issue's 1 m case (campus, min_overlap_m 20, max_range_m 30, see
    ``test_registration.py``): under ``length`` the plan's bridge edge 2-3 shares one straight
    facade (lambda_t ~ 0); under ``geometry`` the planner does not produce such a network."""
    import json
    from pathlib import Path

    from planner.coverage.visibility import compute_visibility
    from planner.pipeline import make_plan
    from planner.site.model import load_site

    site = load_site(samples / "campus.geojson")
    plan = json.loads(
        (Path(__file__).parent / "data" / "campus_plan_overlap20_range30.json").read_text()
    )
    params = PlanParameters.from_json(plan["parameters"])
    xy = np.array([[s["x"], s["y"]] for s in plan["standpoints"]])
    g = pair_geometry(compute_visibility(site, xy, params), site.walls, max_range_m=30.0)
    bridge = int(np.flatnonzero((g.a == 2) & (g.b == 3))[0])
    assert g.shared_m[bridge] == pytest.approx(20.8, abs=0.1)
    assert g.translation_m[bridge] < 1e-6  # one straight facade
    geo = params.replace(registrability="geometry")
    planned = make_plan(site, geo, time_limit_s=30, route=False).plan
    assert planned["solver"]["status"] == "infeasible"
    assert "registrability 'geometry'" in planned["solver"]["message"]


def _lens_m2(r: float, d: float) -> float:
    """Area of the intersection of two discs of radius ``r`` whose centres are ``d`` apart."""
    if d >= 2 * r:
        return 0.0
    return 2 * r * r * math.acos(d / (2 * r)) - 0.5 * d * math.sqrt(4 * r * r - d * d)


def test_ground_annulus_known_answer() -> None:
    """Eq. (8) by hand: 1.5 m height, 85 deg ground incidence, -60 deg lowest beam."""
    from planner.coverage.registrability import ground_annulus

    r_in, r_out = ground_annulus(1.0, 50.0)
    assert r_out == pytest.approx(1.5 * math.tan(math.radians(85.0)))  # 17.145 m
    assert r_in == pytest.approx(1.5 / math.tan(math.radians(60.0)))  # 0.866 m (1 m < h)
    assert ground_annulus(1.0, 10.0)[1] == pytest.approx(math.sqrt(100 - 2.25))  # range-bound
    assert ground_annulus(3.0, 50.0)[0] == pytest.approx(math.sqrt(9 - 2.25))  # min range


def test_edge_without_shared_ground_is_refused_by_the_vertical_term() -> None:
    """An L-shaped building (arms 60 m x 10 m) with the inner corner at (10, 10). Standpoints
    (55, 20) and (20, 55) both scan the inner walls x = 10 and y = 10: by hand 14.3 m of each
    (range 50 m bounds the far wall, incidence 70 deg the near one), so (7) passes with
    lambda_t = 14.3 m and lambda_r = 2 l^3 / 12 / 25^2 = 0.775 m (two perpendicular pieces:
    the translations absorb their midpoints' lever arms), min_constraint_m 0.5 -- but they
    are 49.5 m apart, more than 2 r_out = 34.3 m, so they share
    no ground (eq. (9): A = 0) and nothing fixes their relative height: (10) refuses the edge.
    (45, 25) and (25, 45), 28.3 m apart in the open corner, share the lens of their ground
    discs, A = 2 r^2 acos(d / 2r) - d/2 sqrt(4 r^2 - d^2) = 79.1 m^2 (no occluder in it, the
    r_in holes lie outside it)."""
    from shapely.geometry import box

    from planner.coverage.registrability import ground_annulus, shared_ground_m2
    from planner.coverage.visibility import compute_visibility
    from planner.pipeline import prepare
    from planner.plan.evaluate import evaluate_standpoints
    from planner.site.model import site_from_metric

    site = site_from_metric(
        [box(0, 0, 60, 10).union(box(0, 0, 10, 60))], boundary=box(-5, -5, 70, 70)
    )
    far = np.array([[55.0, 20.0], [20.0, 55.0]])
    near = np.array([[45.0, 25.0], [25.0, 45.0]])
    base = PlanParameters(min_overlap_m=20.0, registrability="geometry", min_constraint_m=0.5)
    g = pair_geometry(compute_visibility(site, far, base), site.walls, max_range_m=50.0)
    assert g.shared_m == pytest.approx([2 * (20 + 21.794 - 27.5)], abs=0.05)
    assert g.translation_m == pytest.approx([20 + 21.794 - 27.5], abs=0.05)  # 14.3 m
    piece = 20 + 21.794 - 27.5
    assert g.rotation_m == pytest.approx([2 * piece**3 / 12 / 25.0**2], rel=0.01)
    assert g.passes(20.0, 0.5).all()  # the planar criterion (7) alone accepts it
    _, r_out = ground_annulus(base.min_range_m, base.max_range_m)
    ab = (np.array([0]), np.array([1]))
    assert shared_ground_m2(site, far, *ab, min_range_m=1.0, max_range_m=50.0) == [0.0]
    lens = _lens_m2(r_out, math.hypot(20.0, 20.0))
    assert lens == pytest.approx(79.1, abs=0.05)
    got = shared_ground_m2(site, near, *ab, min_range_m=1.0, max_range_m=50.0)
    assert got == pytest.approx([lens], abs=2.0)  # 0.5 m raster of the visible ground
    prep = prepare(site, base)
    assert len(evaluate_standpoints(site, base, prep.coverage, far).edges) == 0  # (10)
    no_ground = base.replace(min_ground_m2=0.0)
    assert len(evaluate_standpoints(site, no_ground, prep.coverage, far).edges) == 1
    assert len(evaluate_standpoints(site, base, prep.coverage, near).edges) == 1
    strict = base.replace(min_ground_m2=100.0)  # more than the lens: refused as well
    assert len(evaluate_standpoints(site, strict, prep.coverage, near).edges) == 0
    with pytest.raises(ParameterError, match="min_ground_m2"):
        PlanParameters(min_ground_m2=-1.0)


# --- the fast kernels against the implementation they replaced (tests/_registrability_reference)


def _assert_same_as_reference(site, params: PlanParameters, xy, vis) -> tuple[int, int]:  # type: ignore[no-untyped-def]
    """Pair geometry (2)-(6) to 1e-9, the shared ground (9) and the registrable overlap matrix
    (the decision) exactly as the reference computes them; returns the number of pairs that
    share wall and of those kept."""
    import _registrability_reference as ref

    from planner.coverage.registrability import shared_ground_m2

    r = params.max_range_m
    new, old = (
        pair_geometry(vis, site.walls, max_range_m=r),
        ref.pair_geometry(vis, site.walls, max_range_m=r),
    )
    np.testing.assert_array_equal(new.a, old.a)
    np.testing.assert_array_equal(new.b, old.b)
    np.testing.assert_array_equal(new.shared_m, old.shared_m)  # same sums, same order
    np.testing.assert_allclose(new.translation_m, old.translation_m, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(new.rotation_m, old.rotation_m, rtol=1e-9, atol=1e-9)
    # the weak direction up to sign, where the two eigenvalues are well apart
    dot = np.abs(np.sum(new.weak_direction * old.weak_direction, axis=1))
    np.testing.assert_allclose(np.hypot(*new.weak_direction.T), 1.0, atol=1e-12)
    ok = new.constrained(params.min_constraint_m)
    np.testing.assert_array_equal(ok, old.constrained(params.min_constraint_m))
    distinct = new.translation_m < 0.5 * new.shared_m - 1e-6  # lambda_min < lambda_max
    assert np.all(dot[distinct] > 1 - 1e-9)
    a, b = new.a[ok], new.b[ok]
    kw = {"min_range_m": params.min_range_m, "max_range_m": r, "at_least_m2": params.min_ground_m2}
    area = shared_ground_m2(site, xy, a, b, **kw)
    np.testing.assert_array_equal(area, ref.shared_ground_m2(site, xy, a, b, **kw))
    ov = pairwise_overlap(vis)
    ground = (site, xy, params.min_range_m, params.min_ground_m2)
    args = {"registrability": "geometry", "min_constraint_m": params.min_constraint_m,
            "max_range_m": r, "ground": ground}  # fmt: skip
    got, want = (
        registrable_overlap(ov, vis, site.walls, **args),
        ref.registrable_overlap(ov, vis, site.walls, **args),
    )
    assert (got != want).nnz == 0 and got.nnz == want.nnz
    return len(new.a), (want.nnz - np.count_nonzero(want.diagonal())) // 2


@pytest.mark.parametrize(("name", "max_range_m"), [("square", 35.0), ("campus", 35.0),
                                                   ("campus", 50.0), ("block", 35.0)])  # fmt: skip
def test_fast_registrability_matches_the_reference_on_the_samples(
    samples, name, max_range_m
) -> None:  # type: ignore[no-untyped-def]
    """The sample sites' candidate grids (a random 180 of them, to keep the reference fast):
    the same pairs, quantities to 1e-9 and the same edges as before the speed-up."""
    from planner.coverage.grid import build_candidates
    from planner.coverage.visibility import compute_visibility
    from planner.site.model import load_site

    site = load_site(samples / f"{name}.geojson")
    params = PlanParameters(max_range_m=max_range_m, registrability="geometry", min_overlap_m=10)
    xy = build_candidates(site, params).xy
    xy = xy[np.sort(np.random.default_rng(0).choice(len(xy), min(180, len(xy)), replace=False))]
    vis = compute_visibility(site, xy, params)
    n_pairs, kept = _assert_same_as_reference(site, params.replace(min_ground_m2=10.0), xy, vis)
    assert _assert_same_as_reference(site, params, xy, vis)[1] <= kept
    assert n_pairs > 1000  # not vacuous: the square keeps none (one facade), the others many
    assert kept > 100 or name == "square"


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_fast_registrability_matches_the_reference_on_random_sites(seed: int) -> None:
    """Random boxes (some touching, some rotated) and 40 random standpoints around them."""
    from shapely import affinity
    from shapely.geometry import box

    from planner.coverage.visibility import compute_visibility
    from planner.site.model import site_from_metric

    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(int(rng.integers(2, 7))):
        x, y = rng.uniform(0, 80, 2)
        w, h = rng.uniform(4, 25, 2)
        boxes.append(
            affinity.rotate(box(x, y, x + w, y + h), rng.choice([0.0, rng.uniform(0, 90)]))
        )
    bld = [g for g in shapely.get_parts(shapely.union_all(boxes)) if g.area > 1]
    site = site_from_metric(bld, boundary=box(-20, -20, 120, 120))
    solid = shapely.union_all(bld).buffer(0.5)
    pts = rng.uniform(-15, 115, (400, 2))
    free = pts[~shapely.contains_xy(solid, pts[:, 0], pts[:, 1])]
    xy = free[:40]
    params = PlanParameters(
        max_range_m=float(rng.uniform(20, 50)), registrability="geometry",
        min_constraint_m=float(rng.uniform(0.5, 5)), min_ground_m2=float(rng.uniform(0, 80)),
    )  # fmt: skip
    vis = compute_visibility(site, xy, params)
    if pairwise_overlap(vis).nnz <= len(xy) + 2:
        return  # nothing shared at all: nothing to compare
    _assert_same_as_reference(site, params, xy, vis)


def test_common_bits_against_boolean_windows() -> None:
    """The shifted word-wise AND + popcount of eq. (9) against numpy boolean windows at every
    offset sign, including offsets past a 64-bit word boundary."""
    from planner.coverage.registrability import _common_bits

    rng = np.random.default_rng(3)
    width, nw = 75, 2
    masks = rng.random((6, width, width)) < 0.6
    bits = np.zeros((6, width, nw * 8), np.uint8)
    bits[:, :, : (width + 7) // 8] = np.packbits(masks, axis=2, bitorder="little")
    words = bits.view("<u8")
    oi = np.array([0, 3, -70, 10, 64, -1], np.int64)
    oj = np.array([0, -66, 5, 70, -2, 63], np.int64)
    a, b = np.array([0, 0, 1, 2, 3, 4, 5, 5], np.int64), np.array([1, 2, 3, 4, 5, 0, 1, 5])
    got = _common_bits(words, oi, oj, a, b.astype(np.int64))
    for k in range(len(a)):
        u, v = a[k], b[k]
        grid_u = {(oi[u] + r, oj[u] + c) for r, c in zip(*np.nonzero(masks[u]), strict=True)}
        grid_v = {(oi[v] + r, oj[v] + c) for r, c in zip(*np.nonzero(masks[v]), strict=True)}
        assert got[k] == len(grid_u & grid_v), k


def test_closed_form_eigen_matches_lapack() -> None:
    """:func:`_eig2` against ``numpy.linalg.eigh`` on PSD 2x2 matrices: random, diagonal,
    isotropic, rank one, zero, and nearly singular (1e-8 of the largest)."""
    from planner.coverage.registrability import _eig2

    rng = np.random.default_rng(5)
    mats = [rng.normal(size=(2, 3)) for _ in range(200)]
    mats = [m @ m.T for m in mats]
    mats += [np.diag([3.0, 1.0]), np.diag([1.0, 3.0]), np.eye(2) * 2, np.zeros((2, 2))]
    mats.append(np.outer([1.0, 2.0], [1.0, 2.0]))
    for t in rng.uniform(0, np.pi, 50):
        u = np.array([np.cos(t), np.sin(t)])
        mats.append(20.0 * np.outer(u, u) + 2e-7 * np.eye(2))
    for m in mats:
        big, small, x, y = _eig2(m[0, 0], m[0, 1], m[1, 1])
        lam, vec = np.linalg.eigh(m)
        lam = np.clip(lam, 0, None)
        assert big == pytest.approx(lam[1], rel=1e-12, abs=1e-15)
        assert small == pytest.approx(lam[0], rel=1e-6, abs=1e-14 * max(1.0, lam[1]))
        assert math.hypot(x, y) == pytest.approx(1.0)
        if lam[1] - lam[0] > 1e-9 * lam[1]:
            assert abs(x * vec[0, 0] + y * vec[1, 0]) == pytest.approx(1.0, abs=1e-9)
