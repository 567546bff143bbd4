"""Generate the teaching notebooks (run: ``.venv/bin/python notebooks/make_notebooks.py``).

The ``.ipynb`` files in this folder are the product of this script: their cells are written here
as plain Python/Markdown strings so that they can be reviewed (and diffed) as source. The files
are written without outputs and with stable cell ids, so regenerating an unchanged notebook
gives a byte-identical file. ``tests/test_notebooks.py`` checks that the files are up to date
and executes every notebook top to bottom.

Notebooks are executed with this folder as the working directory: they find the repository as
``Path.cwd().parent``.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import nbformat
from nbformat import NotebookNode

HERE = Path(__file__).resolve().parent

#: Kernel every notebook asks for (the venv's ipykernel).
KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}

Cell = tuple[str, str]  # ("md" | "code", source)


def md(text: str, *more: str) -> Cell:
    """A Markdown cell: ``text`` dedented, then each of ``more`` as a further paragraph."""
    return ("md", "\n\n".join([textwrap.dedent(text).strip("\n"), *more]))


def code(text: str) -> Cell:
    """A code cell (source dedented and stripped)."""
    return ("code", textwrap.dedent(text).strip("\n"))


# --------------------------------------------------------------------------------------------
# Shared source: the first code cell of every notebook (paths and plotting by hand)
# --------------------------------------------------------------------------------------------

SETUP = '''
%matplotlib inline
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import shapely
from matplotlib.collections import LineCollection
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath

# The notebooks run with notebooks/ as the working directory; the repository is its parent.
ROOT = Path.cwd().resolve().parent
SAMPLES = ROOT / "sample_sites"
if not SAMPLES.is_dir():
    raise FileNotFoundError(
        f"{SAMPLES} not found: open this notebook with the notebooks/ folder as the working "
        "directory (Jupyter does this when you open it from there)."
    )
sys.path.insert(0, str(ROOT))  # `planner` (already importable in the project's .venv)
plt.rcParams.update({"figure.figsize": (7, 5), "figure.dpi": 90, "axes.grid": False})


def polygon_patch(poly, origin, **style) -> PathPatch:
    """A matplotlib patch of a shapely (Multi)Polygon, holes included (coordinates - origin)."""
    verts, codes = [], []
    for part in shapely.get_parts(shapely.orient_polygons(poly)):
        for ring in [part.exterior, *part.interiors]:
            xy = np.asarray(ring.coords)[:, :2] - origin
            verts.append(xy)
            codes.append([MplPath.MOVETO] + [MplPath.LINETO] * (len(xy) - 2) + [MplPath.CLOSEPOLY])
    return PathPatch(MplPath(np.concatenate(verts), np.concatenate(codes)), **style)


def draw_site(ax, site, origin, *, walls: bool = True, boundary: bool = True) -> None:
    """Buildings (grey), obstacles (dark), restricted areas (red hatch), boundary, walls."""
    if boundary:
        ax.add_patch(polygon_patch(site.boundary, origin, fc="none", ec="0.55", ls="--", lw=1))
    for b in site.buildings:
        ax.add_patch(polygon_patch(b, origin, fc="0.82", ec="0.45", lw=0.6))
    for o in site.obstacles:
        ax.add_patch(polygon_patch(o, origin, fc="0.3", ec="0.2", lw=0.6))
    for r in site.restricted:
        ax.add_patch(polygon_patch(r, origin, fc="#f6d5d5", ec="#c00000", hatch="//", lw=0.6))
    if walls:
        w = site.walls
        segs = np.stack([w.start, w.end], axis=1) - origin
        ax.add_collection(LineCollection(segs[w.target], colors="k", linewidths=1.4))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m, local)")
    ax.set_ylabel("y (m, local)")


def wall_points(site, wall, t0, t1, origin):
    """Segments ``(k, 2, 2)`` of wall intervals ``[t0, t1]`` (metres along the wall) - origin."""
    w = site.walls
    a = w.point_at(np.asarray(wall), np.asarray(t0)) - origin
    b = w.point_at(np.asarray(wall), np.asarray(t1)) - origin
    return np.stack([a, b], axis=1)
'''

SCIP_NOTE = (
    "*SCIP may print two harmless `ERROR` lines about event handlers below a cell: a known quirk "
    "of this OR-Tools build (see `shared/notes/method.md`), not a failure.*"
)


# --------------------------------------------------------------------------------------------
# 01 — the art gallery problem for a scanner
# --------------------------------------------------------------------------------------------

NB01: list[Cell] = [
    md(r"""
    # 1 · The art gallery problem for a laser scanner

    The classic *art gallery problem* asks for the fewest guards that together see every wall
    of a gallery. Stop-and-go laser scanning asks the same question outdoors: where must a
    panoramic scanner stop so that every facade is scanned? A scanner is not an ideal guard:

    * it only measures between a **minimum and a maximum range** (`min_range_m`, `max_range_m`),
    * it needs a **good incidence angle**: beams more than `max_incidence_deg` off the wall's
      normal graze the wall and are useless,
    * buildings (and obstacles) **occlude** each other.

    This notebook computes, for one standpoint, the *exact* part of every wall it scans (a few
    intervals per wall, no sampling), checks it against brute-force ray sampling, and then cuts
    the walls into the **pieces** on which the set of scanning standpoints is constant — the
    step that turns the continuous problem into a finite set cover (notebook 2).
    """),
    code(
        SETUP
        + """
from shapely.geometry import box

from planner.coverage.pieces import build_coverage
from planner.coverage.grid import build_candidates
from planner.coverage.reference import sampled_visibility  # the ray-sampling test oracle
from planner.params import PlanParameters
from planner.site.model import load_site, site_from_metric
from planner.coverage.visibility import compute_visibility
"""
    ),
    md(r"""
    ## Walls and outward normals

    The walls are the edges of the **union** of the building footprints (a wall shared by two
    touching buildings is not a wall). Every wall edge is oriented with the building on its
    left, so its outward unit normal $n$ points to the right, away from the material. A
    scanner can only see a wall from its outer side.

    The teaching site `square.geojson` is one 20 m × 20 m building. Coordinates are in the UTM
    zone of the site; we draw them relative to a local origin.
    """),
    code("""
    square = load_site(SAMPLES / "square.geojson")
    W = square.walls
    origin = np.round(W.start.min(axis=0), -1)  # local origin at the building's south-west corner
    print(f"CRS {square.crs}, {len(W)} walls, local origin {origin}")
    print(" wall   start (local)     end (local)    length    outward normal")
    for i in range(len(W)):
        s, e = W.start[i] - origin, W.end[i] - origin
        n = W.normal[i]
        print(f"  {i}   ({s[0]:5.1f}, {s[1]:5.1f})   ({e[0]:5.1f}, {e[1]:5.1f})   "
              f"{W.length[i]:6.2f} m   ({n[0]:+.2f}, {n[1]:+.2f})")

    fig, ax = plt.subplots(figsize=(5, 5))
    draw_site(ax, square, origin)
    mid = 0.5 * (W.start + W.end) - origin
    ax.quiver(mid[:, 0], mid[:, 1], W.normal[:, 0], W.normal[:, 1], color="tab:red",
              scale=0.25, scale_units="xy", width=0.012)
    for i, (m, n) in enumerate(zip(mid, W.normal)):
        ax.annotate(f"wall {i}", m + 7 * n, ha="center", va="center")
    ax.set_xlim(-15, 35)
    ax.set_ylim(-15, 35)
    ax.set_title("square.geojson: walls and outward normals (red)");
    """),
    md(r"""
    ## The exact scanned interval of one standpoint

    Take a standpoint $p$ and a straight wall with start $a$, unit direction $d$, outward normal
    $n$ and length $L$. Measure positions on the wall by arc length $t\in[0, L]$ and let

    * $d_\perp = (p-a)\cdot n$ — the perpendicular distance ($p$ must be on the outer side:
      $d_\perp > 0$),
    * $t_\perp = (p-a)\cdot d$ — the foot of the perpendicular.

    The wall point at $t$ is at distance $\sqrt{d_\perp^2 + (t-t_\perp)^2}$, and its beam makes
    the angle $\arctan(|t-t_\perp|/d_\perp)$ with the normal. So every scanner constraint is an
    interval in $t$:

    1. **incidence cone**: $|t - t_\perp| \le d_\perp \tan\alpha$, $\alpha$ = `max_incidence_deg`;
    2. **range annulus**:
       $\sqrt{d_{min}^2 - d_\perp^2} \le |t-t_\perp| \le \sqrt{d_{max}^2 - d_\perp^2}$
       (the inner part only matters when $d_\perp < d_{min}$: then it cuts a hole and leaves
       two intervals);
    3. the wall itself: $0 \le t \le L$.

    Below we compute these intervals by hand for three standpoints of a *short-range* scanner
    ($d_{max}$ = 20 m, so that the range limit shows; $d_{min}$ = 1 m, $\alpha$ = 70°) and
    compare them with `planner.coverage.visibility.compute_visibility`. (A single convex building cannot
    occlude its own front walls, so occlusion plays no role yet.) Standpoint C stands only
    0.6 m from the north wall — closer than a real standpoint may (clearance), but it shows the
    range hole.
    """),
    code("""
    SHORT = PlanParameters(max_range_m=20.0)  # paper's values otherwise: 1 m, 70 degrees
    viewers = {"A": (-6.0, -5.0), "B": (29.0, 29.0), "C": (5.0, 20.6)}  # local coordinates
    P = np.array(list(viewers.values())) + origin


    def by_hand(p, params):
        # Allowed intervals (1)-(3) on every wall for viewer p: list of (wall, t0, t1).
        rel = p - W.start
        h = np.einsum("ij,ij->i", rel, W.normal)      # d_perp per wall
        tp = np.einsum("ij,ij->i", rel, W.direction)  # t_perp per wall
        out = []
        for w in np.flatnonzero(h > 0):  # only walls whose outer side p is on
            cone = h[w] * params.tan_incidence                           # (1)
            reach = np.sqrt(max(params.max_range_m**2 - h[w] ** 2, 0.0))  # (2), outer circle
            lo = max(tp[w] - min(cone, reach), 0.0)                       # (3)
            hi = min(tp[w] + min(cone, reach), W.length[w])
            hole = np.sqrt(max(params.min_range_m**2 - h[w] ** 2, 0.0))   # (2), inner circle
            parts = [(lo, hi)]
            if hole > 0:  # closer than min_range_m: a hole around the foot of the perpendicular
                parts = [(lo, min(hi, tp[w] - hole)), (max(lo, tp[w] + hole), hi)]
            out += [(int(w), a, b) for a, b in parts if b > a]
        return out


    vis = compute_visibility(square, P, SHORT)
    print("viewer wall   by hand (t0, t1) m      planner (t0, t1) m")
    for k, name in enumerate(viewers):
        mine = by_hand(P[k], SHORT)
        theirs = list(zip(*vis.of(k)))
        for (w, a, b), (w2, a2, b2) in zip(mine, theirs, strict=True):
            print(f"   {name}    {w}    ({a:6.3f}, {b:6.3f})       ({a2:6.3f}, {b2:6.3f})")
            assert w == w2 and abs(a - a2) < 1e-5 and abs(b - b2) < 1e-5
    print("hand computation and planner agree to 1e-5 m")
    """),
    code("""
    colors = {"A": "tab:blue", "B": "tab:orange", "C": "tab:green"}
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    draw_site(ax, square, origin)
    for k, name in enumerate(viewers):
        w, t0, t1 = vis.of(k)
        segs = wall_points(square, w, t0, t1, origin)
        p = P[k] - origin
        ax.add_collection(LineCollection(segs, colors=colors[name], linewidths=5, alpha=0.8))
        rays = np.concatenate([np.stack([np.broadcast_to(p, (len(segs), 2)), segs[:, j]], 1)
                               for j in (0, 1)])
        ax.add_collection(LineCollection(rays, colors=colors[name], linewidths=0.7, linestyles=":"))
        ax.plot(*p, "o", color=colors[name], ms=8)
        ax.annotate(name, p, xytext=(8, 4), textcoords="offset points", fontsize=12)
    ax.add_patch(plt.Circle(P[1] - origin, SHORT.max_range_m, fc="none", ec=colors["B"], ls="--"))
    ax.add_patch(plt.Circle(P[2] - origin, SHORT.min_range_m, fc="none", ec=colors["C"], ls="--"))
    ax.set_xlim(-10, 32)
    ax.set_ylim(-10, 32)
    ax.set_title("Scanned (thick) from A, B, C; dashed: B's 20 m and C's 1 m range");
    """),
    md(r"""
    A is limited by the **incidence cone** (the dotted rays to the far ends of its intervals
    make 70° with the normals), B by the **range** (the far ends of its intervals lie on the
    dashed 20 m circle), and C, too close to the wall, scans two short pieces on either side
    of the 1 m **range hole**.

    ## Occlusion: shadows are central projections

    Now a small site with two buildings, built directly in metres with
    `planner.site.model.site_from_metric`: a long hall and a kiosk in front of it. Seen from $p$, the
    kiosk hides the part of the hall's facade that lies behind it: the **central projection**
    of the kiosk from $p$ onto the facade's line. For a convex occluder the shadow runs between
    the projections of its two extreme corners, so it is again an interval, and the scanned
    set is the allowed interval minus the union of all shadows — exact interval arithmetic.
    """),
    code("""
    hall = box(0, 20, 40, 32)    # its south facade (y = 20) is what we look at
    kiosk = box(14, 10, 20, 14)  # in front of the hall: it casts a shadow
    two = site_from_metric([hall, kiosk], boundary=box(-10, 0, 50, 42), crs="EPSG:32632",
                           name="hall and kiosk")
    o2 = np.zeros(2)  # this site is drawn in its own coordinates
    PAPER = PlanParameters()  # the paper's scanner: 1-50 m, 70 degrees
    p = np.array([17.0, 2.0])
    vis2 = compute_visibility(two, p[None], PAPER)
    W2 = two.walls
    facade = int(np.argmin(np.abs(W2.start[:, 1] - 20) + np.abs(W2.end[:, 1] - 20)))

    # By hand: project the kiosk's four corners from p onto the facade's line y = 20.
    corners = np.asarray(kiosk.exterior.coords)[:4]
    x_proj = p[0] + (corners[:, 0] - p[0]) * (20 - p[1]) / (corners[:, 1] - p[1])
    print(f"kiosk's shadow on the facade (by hand): x in [{x_proj.min():.3f}, "
          f"{x_proj.max():.3f}] m")

    w, t0, t1 = vis2.of(0)
    on = w == facade
    xa = W2.point_at(w[on], t0[on])[:, 0]
    xb = W2.point_at(w[on], t1[on])[:, 0]
    print("planner: scanned parts of the facade, x in",
          ", ".join(f"[{min(a, b):.3f}, {max(a, b):.3f}]" for a, b in sorted(zip(xa, xb))))
    print("other walls scanned:", [(int(k), round(float(b - a), 3)) for k, a, b in
                                   zip(w[~on], t0[~on], t1[~on])], "(wall, metres)")
    """),
    code("""
    fig, ax = plt.subplots(figsize=(7, 5.5))
    draw_site(ax, two, o2)
    ax.add_collection(LineCollection(wall_points(two, w, t0, t1, o2), colors="tab:blue",
                                     linewidths=5, alpha=0.8, label="scanned"))
    for xe in x_proj:
        ax.plot([p[0], xe], [p[1], 20.0], ":", color="tab:red", lw=0.9)
    ax.plot([x_proj.min(), x_proj.max()], [20.5, 20.5], color="tab:red", lw=3,
            label="shadow (by hand)")
    ax.plot(*p, "o", color="tab:blue", ms=8)
    ax.legend(loc="upper right")
    ax.set_xlim(-10, 50)
    ax.set_ylim(0, 42)
    ax.set_title("Scanned = allowed interval minus the kiosk's shadow");
    """),
    md(r"""
    ## Check: brute-force ray sampling

    `planner/coverage/reference.py`, a slow test oracle, shares no code with the exact kernel: it
    samples every wall densely and tests each sample point on its own (front side, incidence,
    range, and a shapely `intersects` between the straight ray and every building). Both answer the same yes/no
    question at every sample point, so they must agree at every sample — a disagreement could
    only be a sample lying (up to round-off) on an interval end. Sampling locates the interval
    ends only to one sample step; the exact method has no step at all. We test the standpoints
    above plus 20 random points on the two-building site.
    """),
    code("""
    STEP = 0.01  # metres between samples


    def compare(site, xy, params):
        # (samples, disagreements, largest distance of a disagreement to an exact interval end)
        exact = compute_visibility(site, xy[None], params)
        ew, e0, e1 = exact.of(0)
        n = bad = 0
        worst = 0.0
        for wall, t, ok in sampled_visibility(site, xy, params, step_m=STEP):
            a, b = e0[ew == wall], e1[ew == wall]
            inside = ((t[:, None] >= a) & (t[:, None] <= b)).any(axis=1)
            diff = inside != ok
            n, bad = n + len(t), bad + int(diff.sum())
            if diff.any():
                ends = np.r_[a, b]
                worst = max(worst, float(np.abs(t[diff][:, None] - ends).min(axis=1).max()))
        return n, bad, worst


    rng = np.random.default_rng(1)
    pts = rng.uniform([-10, 0], [50, 42], size=(200, 2))
    pts = pts[~shapely.intersects_xy(two.blocked(), pts[:, 0], pts[:, 1])][:20]
    cases = [("square", name, square, P[k], SHORT) for k, name in enumerate(viewers)]
    cases += [("hall+kiosk", "p", two, p, PAPER)]
    cases += [("hall+kiosk", f"random {i}", two, q, PAPER) for i, q in enumerate(pts)]
    rows = [(s, v, *compare(site, xy, prm)) for s, v, site, xy, prm in cases]
    print("site         viewer      samples  disagree")
    for s, v, n, bad, _ in rows[:6]:
        print(f"{s:12s} {v:10s} {n:8d} {bad:9d}")
    print("...")
    total = sum(r[2] for r in rows)
    bad = sum(r[3] for r in rows)
    worst = max(r[4] for r in rows)
    print(f"all {len(rows)} viewers: {total} samples, {bad} disagree"
          + (f", all within {worst * 1000:.2f} mm of an exact interval end" if bad else "")
          + f" (sample step {STEP * 1000:.0f} mm)")
    assert worst <= STEP / 2 + 1e-3
    """),
    code("""
    wall, t, ok = sampled_visibility(two, p, PAPER, step_m=0.25)[facade]
    fig, ax = plt.subplots(figsize=(8, 1.8))
    for a, b in zip(t0[on], t1[on]):
        ax.axvspan(a, b, 0.55, 0.95, color="tab:blue", alpha=0.6)
    ax.scatter(t, np.full(len(t), 0.3), c=np.where(ok, "tab:green", "tab:red"), s=8)
    ax.set_ylim(0, 1)
    ax.set_yticks([0.3, 0.75], ["rays (green = hit)", "exact intervals"])
    ax.set_xlabel("t along the hall's facade (m)")
    ax.set_xlim(0, W2.length[facade])
    ax.set_title("Exact intervals vs. one ray every 25 cm");
    """),
    md(r"""
    ## Critical points and pieces

    Do this for **every** candidate standpoint (the grid of notebook 2, step `grid_step_m`):
    the end points of all scanned intervals on a wall are its **critical points**. Between two
    consecutive critical points the set of candidates that scan the wall does not change, so
    one representative per such **piece** is enough: a set of standpoints that scans every
    piece scans the whole continuous wall. Pieces scanned by exactly the same candidates are
    merged into **groups** (their lengths add): the columns of the set-cover matrix.
    `planner.coverage.pieces.build_coverage` does all of this with one sweep per wall.
    """),
    code("""
    import time

    tic = time.perf_counter()
    cands = build_candidates(two, PAPER)
    cov = build_coverage(two, PAPER, cands)
    print(f"{len(cands)} candidates (grid {PAPER.grid_step_m} m), "
          f"{len(cov.visibility.t0)} exact intervals, {len(cov.piece_wall)} pieces, "
          f"{cov.scan.shape[1]} groups of identical candidate sets "
          f"({time.perf_counter() - tic:.2f} s)")
    print(f"target wall {cov.wall_length_m:.1f} m, unobservable {cov.unobservable_length_m:.2f} m")
    on_f = cov.piece_wall == facade
    print(f"hall facade: {on_f.sum()} pieces; candidates per piece from "
          f"{cov.piece_count[on_f].min()} to {cov.piece_count[on_f].max()}")
    """),
    code("""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5), width_ratios=[1.2, 1])
    draw_site(ax, two, o2, walls=False)
    segs = wall_points(two, cov.piece_wall, cov.piece_t0, cov.piece_t1, o2)
    lc = LineCollection(segs, array=cov.piece_count, cmap="viridis", linewidths=5)
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, label="candidates scanning the piece")
    ax.plot(*cands.xy.T, ".", color="0.6", ms=1.5)
    ax.set_title("Pieces: how many candidates scan them")
    order = np.argsort(cov.piece_t0[on_f])
    t_left = cov.piece_t0[on_f][order]
    bx.step(np.r_[t_left, cov.piece_t1[on_f][order][-1]],
            np.r_[cov.piece_count[on_f][order], cov.piece_count[on_f][order][-1]], where="post")
    bx.set_xlabel("t along the hall's facade (m)")
    bx.set_ylabel("candidates")
    bx.set_title(f"{on_f.sum()} pieces on one facade (steps = critical points)");
    """),
    md(r"""
    ## Summary

    * A standpoint scans a straight wall in at most a few **exact intervals**: incidence cone
      $|t-t_\perp| \le d_\perp\tan\alpha$, range annulus, wall extent, minus the central
      projections (shadows) of the occluders.
    * Brute-force ray sampling agrees at every sample point; it only locates the interval ends
      to one sample step, while the exact intervals need no step.
    * The interval ends of all candidates cut the walls into **pieces** with constant candidate
      sets; covering one point per piece covers the walls. Notebook 2 chooses the fewest
      standpoints that cover all pieces.
    """),
]


# --------------------------------------------------------------------------------------------
# 02 — set cover
# --------------------------------------------------------------------------------------------

NB02: list[Cell] = [
    md(r"""
    # 2 · Where to stop: the standpoint problem as a set cover

    Notebook 1 cut every wall into **pieces** $r$ such that each candidate standpoint $p$
    either scans a piece completely or not at all. Choosing standpoints is then a **set
    cover**: one binary variable $x_p$ per candidate ($x_p = 1$: stop there), and

    $$\min \sum_p x_p \quad\text{s.t.}\quad
      \sum_{p \text{ scans } r} x_p \ge 1 \;\;\text{for every piece } r, \qquad x_p\in\{0,1\}.$$

    This notebook builds the coverage matrix, solves the square teaching case (exactly 2
    standpoints — and why), shows on a tiny hand-made matrix how the greedy heuristic can be
    far from optimal, and plans the campus sample without the registrability constraint
    (that is notebook 3).
    """),
    code(
        SETUP
        + """
import itertools
import time

from planner.coverage.pieces import cover_problem
from planner.network.greedy import greedy_cover
from planner.network.milp import NetworkOptions, check_solution, solve_network
from planner.params import PlanParameters
from planner.pipeline import make_plan, prepare
from planner.network.problem import problem_from_matrix
from planner.site.model import load_site
from planner.coverage.visibility import compute_visibility
"""
    ),
    md(r"""
    ## The coverage matrix of the square

    `planner.pipeline.prepare` builds the candidate grid (1.5 m, at least `clearance_m` = 1 m
    from the building) and the exact coverage; `planner.coverage.pieces.cover_problem` turns it into
    the frozen MILP input: the boolean matrix `scan` (candidates × merged pieces). It also drops
    every candidate whose scanned set lies inside another candidate's (such a candidate is
    never needed — swap it for the bigger one; of several identical rows one is kept). On the
    square only four candidates survive, one per corner region, each scanning two whole walls.
    """),
    code("""
    square = load_site(SAMPLES / "square.geojson")
    origin = np.round(square.walls.start.min(axis=0), -1)
    PLAIN = PlanParameters(connectivity=False)
    prep = prepare(square, PLAIN)
    cov = prep.coverage
    problem = cover_problem(cov, PLAIN, n_walls=len(square.walls))
    print(f"coverage matrix: {cov.scan.shape[0]} candidates x {cov.scan.shape[1]} merged pieces")
    print(f"after dropping dominated candidates: {problem.scan.shape[0]} x {problem.scan.shape[1]}")
    for k, q in enumerate(problem.xy - origin):
        length = problem.piece_target_length_m[problem.scan[k].indices].sum()
        print(f"  kept candidate {k} at local ({q[0]:5.1f}, {q[1]:5.1f}) scans {length:5.2f} m")

    centre = np.asarray(square.buildings[0].centroid.coords[0])
    angle = np.arctan2(*(cov.xy - centre).T[::-1])  # sort rows by direction from the building
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 3.6), width_ratios=[2.5, 1])
    ax.imshow(cov.scan[np.argsort(angle)].toarray(), aspect="auto", interpolation="nearest",
              cmap="Greys")
    ax.set_xlabel("merged wall pieces (in order along the walls)")
    ax.set_ylabel("candidate (by direction)")
    ax.set_title("scan[p, r]: candidate p scans piece r")
    bx.imshow(problem.scan.toarray(), aspect="auto", interpolation="nearest", cmap="Greys")
    bx.set_yticks(range(problem.scan.shape[0]))
    bx.set_xlabel("merged wall pieces")
    bx.set_title("undominated rows only");
    """),
    md(r"""
    ## Why the square needs exactly 2 standpoints

    A wall can only be scanned from its outer side, i.e. from the open half-plane beyond its
    line. For a rectangle, the outer half-planes of two **opposite** walls are disjoint (the
    building lies between them), so a standpoint outside a convex rectangular building sees
    **at most 2 walls** — one of each opposite pair. Four walls need at least $\lceil 4/2\rceil
    = 2$ standpoints. Two suffice: a standpoint on the diagonal beyond a corner, at distance $a$
    from both walls, sees the whole 20 m wall when $20 + a \le a\tan 70°$, i.e. $a \ge 11.5$ m.
    The map confirms it: no candidate scans more than 2 walls.
    """),
    code("""
    vis = cov.visibility
    pairs = np.unique(np.stack([vis.viewer, vis.wall], axis=1), axis=0)  # (viewer, wall) seen
    walls_seen = np.bincount(pairs[:, 0], minlength=len(cov.xy))
    print("largest number of walls one candidate scans:", walls_seen.max())
    print(f"a >= 20 / (tan 70 - 1) = {20 / (np.tan(np.radians(70)) - 1):.2f} m")

    net = solve_network(problem, NetworkOptions(connectivity=False))
    chosen = problem.xy[net.chosen]
    print(f"optimum: {net.objective} standpoints ({net.status}, lower bound {net.bound:g}); "
          f"independent check: {check_solution(problem, net.chosen, connectivity=False) or 'ok'}")
    assert walls_seen.max() == 2 and net.objective == 2 and net.status == "optimal"

    fig, ax = plt.subplots(figsize=(6, 6))
    sc = ax.scatter(*(cov.xy - origin).T, c=walls_seen, cmap="viridis", s=6, vmin=0, vmax=2)
    fig.colorbar(sc, ax=ax, label="walls scanned", ticks=[0, 1, 2])
    draw_site(ax, square, origin)
    ax.plot(*(chosen - origin).T, "r*", ms=16, label="optimal standpoints")
    ax.legend(loc="upper right")
    ax.set_title("Candidates by number of walls they scan");
    """),
    md(r"""
    ## Greedy is not optimal: a hand-made instance

    The classic baseline (`planner.network.greedy.greedy_cover`) repeatedly takes the candidate that
    scans the most still-uncovered wall length. Here is a matrix on which it fails badly. Eight
    pieces form two rows of four columns with lengths 1, 2, 4, 8 m. Candidates `R0` and `R1`
    scan one row each (15 m); candidates `C0`–`C3` scan one column in both rows (2, 4, 8,
    16 m). Greedy first takes `C3` (16 m > 15 m), then `C2` (8 m > 7 m), … and ends with 4
    standpoints; the optimum is `R0` + `R1`. With $k$ columns greedy needs $k$ — the
    logarithmic worst case of greedy set cover.
    """),
    code("""
    names = ["R0", "R1", "C0", "C1", "C2", "C3"]
    col_len = np.array([1.0, 2.0, 4.0, 8.0])
    lengths = np.r_[col_len, col_len]            # pieces 0-3: row 0, pieces 4-7: row 1
    scan = np.zeros((6, 8), bool)
    scan[0, :4] = scan[1, 4:] = True             # R0, R1
    for k in range(4):
        scan[2 + k, [k, 4 + k]] = True           # C0..C3
    toy = problem_from_matrix(scan, lengths)

    greedy = greedy_cover(toy, connectivity=False)
    best = solve_network(toy, NetworkOptions(connectivity=False))
    brute = min((set(s) for r in range(1, 7) for s in itertools.combinations(range(6), r)
                 if scan[list(s)].any(axis=0).all()), key=len)
    print("greedy :", [names[i] for i in greedy])
    print("MILP   :", [names[i] for i in best.chosen], f"({best.status}, by {best.solved_by!r})")
    print("all 63 subsets tried, smallest cover:", [names[i] for i in sorted(brute)])
    assert len(greedy) == 4 and best.objective == len(brute) == 2
    """),
    code("""
    fig, axes = plt.subplots(1, 2, figsize=(11, 2.6), sharey=True)
    x0 = np.r_[0, np.cumsum(col_len)[:-1]]
    for ax, pick, title in [(axes[0], greedy, f"greedy: {len(greedy)} standpoints"),
                            (axes[1], best.chosen, f"optimal: {len(best.chosen)} standpoints")]:
        for x, L in zip(x0, col_len):
            for row in (0, 1):
                ax.add_patch(plt.Rectangle((x, row), L, 0.9, fc="0.9", ec="k"))
        for n_, i in enumerate(pick):
            if names[i][0] == "R":
                row = int(names[i][1])
                ax.add_patch(plt.Rectangle((0, row + 0.3), 15, 0.3, color=f"C{n_}", alpha=0.7))
            else:
                k = int(names[i][1])
                ax.add_patch(plt.Rectangle((x0[k] + 0.15 * col_len[k], 0), 0.7 * col_len[k], 1.9,
                                           color=f"C{n_}", alpha=0.5))
            ax.text(16, 1.9 - 0.45 * n_, names[i], color=f"C{n_}", fontsize=11)
        ax.set_xlim(-0.5, 19)
        ax.set_ylim(-0.1, 2.1)
        ax.set_title(title)
        ax.set_xlabel("metres (grey boxes: the pieces, 1, 2, 4, 8 m long)")
        ax.set_yticks([0.45, 1.45], ["row 0", "row 1"])
    """),
    md(
        r"""
    ## The campus sample, without connectivity

    `planner.pipeline.make_plan` runs the whole chain — grid, exact visibility, pieces,
    presolve, the MILP (SCIP through OR-Tools MathOpt) and an independent re-check of the
    result from fresh exact intervals. Here `connectivity=False` (plain cover) and a coarser
    3 m grid keep the notebook fast; the command line uses the paper's 1.5 m grid
    (`.venv/bin/python -m planner plan sample_sites/campus.geojson --no-connectivity`).
    """,
        SCIP_NOTE,
    ),
    code("""
    campus = load_site(SAMPLES / "campus.geojson")
    o3 = np.round(campus.walls.start.min(axis=0), -1)
    params = PlanParameters(connectivity=False, grid_step_m=3.0)
    tic = time.perf_counter()
    result = make_plan(campus, params, route=False, time_limit_s=20)
    plan = result.plan
    s = plan["solver"]
    ms = s["model_size"]
    print(f"{len(result.prepared.candidates)} candidates, {result.problem.n_candidates} "
          f"undominated (counting every wall, as overlap does); presolve leaves "
          f"{ms['candidates_after']} candidates x {ms['pieces_after']} pieces "
          f"({time.perf_counter() - tic:.1f} s)")
    print(f"status {s['status']}: {s['objective']} standpoints (bound {s['bound']}); "
          f"greedy baseline: {s['greedy_count']}")
    c = plan["coverage"]
    print(f"walls {c['wall_length_m']} m, unobservable {c['unobservable_length_m']} m, "
          f"covered {c['covered_length_m']} m = {c['coverage_pct']} % of the observable wall")
    """),
    code("""
    xy = np.array([[sp["x"], sp["y"]] for sp in plan["standpoints"]])
    vis = compute_visibility(campus, xy, params)
    fig, ax = plt.subplots(figsize=(10, 6.5))
    draw_site(ax, campus, o3)
    for k in range(len(xy)):
        w, t0, t1 = vis.of(k)
        keep = campus.walls.target[w]
        segs = wall_points(campus, w[keep], t0[keep], t1[keep], o3)
        segs = segs + 0.45 * (k + 1) * campus.walls.normal[w[keep]][:, None, :]  # side by side
        ax.add_collection(LineCollection(segs, colors=f"C{k}", linewidths=2.2))
        ax.plot(*(xy[k] - o3), "o", color=f"C{k}", ms=10, mec="k")
        ax.annotate(str(k), xy[k] - o3, ha="center", va="center", fontsize=7, color="w")
    x0, y0, x1, y1 = np.asarray(campus.boundary.bounds) - np.r_[o3, o3]
    ax.set_xlim(x0 - 6, x1 + 6)
    ax.set_ylim(y0 - 6, y1 + 6)
    ax.set_title(f"campus: {len(xy)} standpoints (no connectivity); each colour = what one scans");
    """),
    md(r"""
    ## Summary

    * The coverage matrix has one row per (undominated) candidate and one column per merged
      wall piece; the plan is the smallest set of rows that covers every column.
    * On the square, geometry gives the lower bound (≤ 2 walls per standpoint) and the MILP
      proves that 2 suffice.
    * Greedy can be arbitrarily worse than the optimum (here 4 vs 2; on the campus compare the
      greedy baseline printed above); the MILP proves optimality with its bound.
    * Without registrability, neighbouring scans may share nothing — notebook 3 adds the
      overlap constraint that ICP needs.
    """),
]


# --------------------------------------------------------------------------------------------
# 03 — connectivity
# --------------------------------------------------------------------------------------------

NB03: list[Cell] = [
    md(r"""
    # 3 · Registrability: connected standpoint networks

    A stop-and-go scanner records one cloud per standpoint, and the clouds have to be
    **registered** into one model. Without targets, registration is ICP (iterative closest
    point): it aligns two clouds by their common surface, so two scans can only be registered
    if they share enough wall — at least `min_overlap_m` of scanned wall length. This defines
    the **overlap graph** $G$: an edge $\{u,v\}$ when standpoints $u$ and $v$ share at least
    `min_overlap_m`. Every scan can be chained to every other one exactly when the chosen
    standpoints induce a **connected** subgraph of $G$.

    This notebook shows that the plain cover is not registrable, that the square needs 3
    connected standpoints at 10 m overlap, that 25 m is infeasible (and how the planner says
    so), and compares the two MILP formulations of connectivity.
    """),
    code(
        SETUP
        + """
from shapely.geometry import box

from planner.coverage.pieces import cover_problem
from planner.plan.evaluate import evaluate_standpoints
from planner.network.milp import NetworkOptions, check_solution, solve_network
from planner.params import PlanParameters
from planner.pipeline import make_plan, prepare
from planner.site.model import load_site, site_from_metric


def draw_network(ax, xy, edges, origin, *, labels=True):
    # Standpoints (numbered) and overlap edges labelled with the shared wall length.
    for e in edges:
        a, b = xy[e["a"]] - origin, xy[e["b"]] - origin
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="tab:purple", lw=2, alpha=0.7)
        if labels:
            ax.annotate(f"{e['overlap_m']:.1f} m", (a + b) / 2, color="tab:purple", fontsize=9,
                        ha="center", bbox=dict(fc="w", ec="none", alpha=0.7))
    ax.plot(*(xy - origin).T, "o", color="tab:red", ms=11, mec="k")
    for k, q in enumerate(xy - origin):
        ax.annotate(str(k), q, ha="center", va="center", color="w", fontsize=8)
"""
    ),
    md(
        r"""
    ## The plain cover is not registrable

    The optimal plain cover of the square (notebook 2) uses two standpoints at opposite
    corners. Each scans two walls, and they scan **different** walls: they share nothing, so
    ICP has nothing to align.
    """,
        SCIP_NOTE,
    ),
    code("""
    square = load_site(SAMPLES / "square.geojson")
    origin = np.round(square.walls.start.min(axis=0), -1)
    base = PlanParameters(min_overlap_m=10.0)
    prep = prepare(square, base)  # geometry does not depend on min_overlap_m: reuse it below

    plain = make_plan(square, base.replace(connectivity=False), prepared=prep, route=False)
    xy_plain = np.array([[s["x"], s["y"]] for s in plain.plan["standpoints"]])
    ev = evaluate_standpoints(square, base, prep.coverage, xy_plain)
    print(f"plain cover: {len(xy_plain)} standpoints, shared wall length "
          f"{ev.overlap_m[0, 1]:.2f} m, {len(ev.components)} separate groups in the overlap graph")
    assert len(xy_plain) == 2 and len(ev.components) == 2
    """),
    md(r"""
    ## Connected at 10 m: 3 standpoints

    With `min_overlap_m = 10`, two standpoints are no longer enough: to share 10 m they must
    both scan part of one wall, and then together they see at most 3 of the 4 walls. Three
    suffice, e.g. a chain of corner standpoints in which neighbours share a whole wall.
    """),
    code("""
    conn10 = make_plan(square, base, prepared=prep, route=False)
    p10 = conn10.plan
    xy10 = np.array([[s["x"], s["y"]] for s in p10["standpoints"]])
    print(f"status {p10['solver']['status']}: {p10['solver']['objective']} standpoints, "
          f"overlap edges {[(e['a'], e['b'], e['overlap_m']) for e in p10['overlap_edges']]}")
    print(f"largest min_overlap_m that still links every wall: "
          f"{p10['solver']['max_connectable_overlap_m']} m")
    assert p10["solver"]["status"] == "optimal" and len(xy10) == 3

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, xy, edges, title in [(axes[0], xy_plain, [], "plain cover: 2, not registrable"),
                                 (axes[1], xy10, p10["overlap_edges"], "min_overlap_m = 10: 3")]:
        draw_site(ax, square, origin)
        draw_network(ax, xy, edges, origin)
        ax.set_xlim(-28, 48)
        ax.set_ylim(-28, 48)
        ax.set_title(title)
    """),
    md(r"""
    ## At 25 m it is infeasible — and the planner says why

    Every standpoint sees at most two (adjacent) walls (notebook 2). A network that scans all
    four walls contains standpoints that see different sets of walls, and if it is connected,
    some overlap edge joins two such standpoints; they share at most one wall, at most 20 m.
    So no network that scans every wall is registrable above 20 m. The planner does not hand
    back a disconnected plan: it answers `infeasible`, lists the **wall groups** that cannot
    be linked (each can be scanned by one registrable network, no network scans two of them)
    and reports the largest connectable overlap.
    """),
    code("""
    conn25 = make_plan(square, base.replace(min_overlap_m=25.0), prepared=prep, route=False)
    s25 = conn25.plan["solver"]
    print("status:", s25["status"], "| standpoints:", conn25.plan["standpoints"])
    print("largest connectable min_overlap_m:", s25["max_connectable_overlap_m"], "m\\n")
    print(s25["message"])
    assert s25["status"] == "infeasible" and abs(s25["max_connectable_overlap_m"] - 20) < 0.01

    groups = s25["unlinked_wall_groups"]
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 3.4))
    for ax, g in zip(np.atleast_1d(axes), groups):
        draw_site(ax, square, origin)
        segs = np.array(g["segments"]).reshape(-1, 2, 2) - origin
        ax.add_collection(LineCollection(segs, colors="tab:red", linewidths=5))
        ax.set_title(f"walls {g['walls']}: {g['length_m']} m", fontsize=10)
        ax.set_xlim(-8, 28)
        ax.set_ylim(-8, 28)
        ax.set_xlabel("")
        ax.set_ylabel("")
    fig.suptitle("Wall groups that no 25 m-registrable network can link");
    """),
    code("""
    print("min_overlap_m      standpoints")
    print(f"  (no connectivity)  {plain.plan['solver']['objective']}")
    for L in [1.0, 10.0, 19.9, 20.5, 25.0]:
        r = make_plan(square, base.replace(min_overlap_m=L), prepared=prep, route=False)
        s = r.plan["solver"]
        answer = s["objective"] if s["status"] != "infeasible" else "infeasible"
        print(f"  {L:5.1f}              {answer}")
    """),
    md(r"""
    ## Two formulations of connectivity

    `planner.network.milp` writes both out in its module docstring (numbers refer to it). With
    candidates $V$, overlap edges $E$ and neighbourhoods $N(u)$:

    * **Flow** (Shirabe 2005, as in the paper): one root $y_p$ among the scanners of the
      rarest piece (6), flows $f_{uv}\ge 0$ on both directions of every edge; the root emits
      up to $M-1$ units, every other chosen node absorbs one (7), and flow may only enter
      chosen nodes (8). Polynomial size: about $|V| + 2|E|$ variables.
    * **Cuts**: no extra variables; node-separator inequalities
      $x_u + x_v - 1 \le \sum_{s\in S} x_s$ for a separator $S$ of $u$ and $v$ (10) (and their
      anchored form (9)) are added **lazily** in a SCIP callback, only when an integer
      solution is disconnected (and as user cuts on fractional LP points).

    Both are exact; they differ in model size and speed. A small two-building site shows
    the price of registrability, too: compare with the plain cover.
    """),
    code("""
    two = site_from_metric([box(0, 0, 30, 12), box(0, 24, 30, 36)], boundary=box(-15, -15, 45, 51),
                           name="two buildings")
    p2 = PlanParameters(min_overlap_m=10.0)
    prob2 = cover_problem(prepare(two, p2).coverage, p2, n_walls=len(two.walls))
    print(f"{prob2.n_candidates} candidates, {len(prob2.targets)} target pieces, "
          f"{len(prob2.edges())} overlap edges (>= {p2.min_overlap_m:g} m)\\n")
    print("model   standpoints  status    seconds  variables  constraints  lazy cuts  user cuts")
    nets = {}
    for conn, model in [(False, "cuts"), (True, "flow"), (True, "cuts")]:
        net = solve_network(prob2, NetworkOptions(connectivity=conn, connectivity_model=model,
                                                  time_limit_s=20))
        assert not check_solution(prob2, net.chosen, connectivity=conn)  # independent re-check
        nets[(conn, model)] = net
        ms = net.model_size
        print(f"{net.solved_by:7s} {net.objective:8d}     {net.status:9s} {net.seconds:6.2f}  "
              f"{ms.get('variables', '-'):>9}  {ms.get('constraints', '-'):>11}  "
              f"{ms.get('lazy_cuts', '-'):>9}  {ms.get('user_cuts', '-'):>9}")
    print(f"\\ngreedy baseline with connectivity: {nets[(True, 'cuts')].greedy_count} standpoints")
    assert nets[(True, "flow")].objective == nets[(True, "cuts")].objective == 6  # both exact
    assert nets[(False, "cuts")].objective == 4
    """),
    code("""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, key, title in [(axes[0], (False, "cuts"), "plain cover"),
                           (axes[1], (True, "cuts"), "connected, min_overlap_m = 10")]:
        xy = prob2.xy[nets[key].chosen]
        ev = evaluate_standpoints(two, p2, prepare(two, p2).coverage, xy)
        edges = [{"a": int(a), "b": int(b), "overlap_m": ev.overlap_m[a, b]} for a, b in ev.edges]
        draw_site(ax, two, np.zeros(2))
        draw_network(ax, xy, edges, np.zeros(2), labels=False)
        ax.set_title(f"{title}: {len(xy)} standpoints, {len(ev.components)} group(s)")
    """),
    md(r"""
    ## Summary

    * Registrability = connectivity of the chosen standpoints in the overlap graph; the plain
      optimum is usually not registrable (on the square its two scans share nothing).
    * Connectivity costs standpoints (square: 2 → 3 at 10 m; two buildings: 4 → 6) and can be
      impossible: the square cannot be linked above 20 m. The planner then returns
      `infeasible` with the unlinkable wall groups and the largest connectable overlap.
    * Flow and lazy-cut formulations give the same optimum; the cut model is far smaller.
    """),
]


# --------------------------------------------------------------------------------------------
# 04 — route (TSP)
# --------------------------------------------------------------------------------------------

NB04: list[Cell] = [
    md(r"""
    # 4 · In which order? The route as a travelling-salesperson problem

    Once the standpoints are fixed, the robot has to visit them all — on foot, around the
    buildings, keeping `clearance_m` and staying out of restricted areas. This is a
    **travelling-salesperson problem (TSP)** on *walking* distances:

    1. an **octilinear walking graph** on the candidate grid (`planner.coverage.grid`),
    2. walking distances between the standpoints on it (`planner.route.walking`),
    3. the exact TSP: Dantzig–Fulkerson–Johnson ILP with lazy subtour cuts (`planner.route.tsp`),
       compared with nearest neighbour and OR-Tools' routing heuristic, and checked by brute
       force on 7 points,
    4. the route polyline actually to be walked (`planner.route.route`).

    We use the town block sample: 13 buildings, a closed courtyard and a restricted
    construction site.
    """),
    code(
        SETUP
        + """
import itertools

from planner.coverage.grid import build_candidates
from planner.params import PlanParameters
from planner.route.route import plan_route
from planner.site.model import load_site
from planner.route.tsp import check_tour, nearest_neighbour_tour, ortools_routing_tour, solve_tsp
from planner.route.walking import walking_distances
"""
    ),
    md(r"""
    ## The octilinear walking graph

    Candidates are the grid points $(i g, j g)$ in free space (boundary minus buildings and
    obstacles grown by `clearance_m`, minus restricted areas). Each is joined to its 8
    neighbours — horizontal, vertical and diagonal moves of length $g$ or $g\sqrt2$ — when the
    straight move stays in free space. Only the component the robot walks in is **reachable**;
    the closed courtyard is a pocket it cannot enter.
    """),
    code("""
    block = load_site(SAMPLES / "block.geojson")
    origin = np.round(block.walls.start.min(axis=0), -1)
    params = PlanParameters()
    cands = build_candidates(block, params)
    n_comp = len(np.unique(cands.component))
    print(f"{len(cands)} candidates, {len(cands.edges)} moves, {n_comp} components, "
          f"{int(cands.reachable.sum())} reachable, {int((~cands.reachable).sum())} in pockets")

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5), width_ratios=[1.5, 1])
    for a in (ax, bx):
        draw_site(a, block, origin, walls=False)
        a.add_patch(polygon_patch(cands.free, origin, fc="#e8f4e8", ec="none", zorder=0))
    xy = cands.xy - origin
    ax.plot(*xy[cands.reachable].T, ".", ms=1, color="tab:green")
    ax.plot(*xy[~cands.reachable].T, ".", ms=3, color="tab:red", label="unreachable pocket")
    ax.legend(loc="lower right")
    ax.set_title("candidates (green: reachable)")
    window = (xy[:, 0] > 20) & (xy[:, 0] < 42) & (xy[:, 1] > 10) & (xy[:, 1] < 32)
    e = cands.edges[window[cands.edges[:, 0]] & window[cands.edges[:, 1]]]
    bx.add_collection(LineCollection(xy[e], colors="tab:green", linewidths=0.6))
    bx.plot(*xy[window].T, ".", ms=3, color="k")
    bx.set_xlim(20, 42)
    bx.set_ylim(10, 32)
    bx.set_title("zoom: 8-neighbour moves");
    """),
    md(r"""
    ## Walking distances

    We route through 20 standpoints spread over the reachable part of the block (chosen by
    farthest-point sampling so that the example is deterministic and fast; a real plan's
    standpoints come from notebooks 2–3). `walking_distances` runs one Dijkstra per
    standpoint on the walking graph and keeps the shortest-path trees, so every leg can be
    drawn. A walk is never shorter than the straight line, and around buildings it can be
    much longer.
    """),
    code("""
    reach = cands.xy[cands.reachable]
    picked = [int(np.argmin(np.hypot(*(reach - reach.mean(axis=0)).T)))]
    gap = np.hypot(*(reach - reach[picked[0]]).T)
    for _ in range(19):  # farthest-point sampling: the next point is the farthest one
        picked.append(int(np.argmax(gap)))
        gap = np.minimum(gap, np.hypot(*(reach - reach[picked[-1]]).T))
    pts = reach[picked]

    wd = walking_distances(cands, pts)
    D = wd.matrix
    straight = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    iu = np.triu_indices(len(pts), 1)
    ratio = D[iu] / straight[iu]
    print(f"{len(pts)} standpoints, distances in {wd.seconds:.3f} s; walking / straight line: "
          f"median {np.median(ratio):.2f}, max {ratio.max():.2f}")
    a, b = (int(v[np.argmax(ratio)]) for v in iu)

    fig, ax = plt.subplots(figsize=(9, 6))
    draw_site(ax, block, origin, walls=False)
    ax.plot(*(pts - origin).T, "o", color="tab:red", ms=7)
    ax.plot(*(pts[[a, b]] - origin).T, "--", color="0.3", label=f"straight {straight[a, b]:.1f} m")
    ax.plot(*(wd.path(a, b) - origin).T, "-", color="tab:blue", lw=2, label=f"walk {D[a, b]:.1f} m")
    ax.legend(loc="lower right")
    ax.set_title("The leg with the largest detour");
    """),
    md(
        r"""
    ## The exact TSP: DFJ with lazy subtour cuts

    One binary $x_e$ per pair $e=\{u,v\}$ of standpoints, walking distance $w_e$:

    $$\min \sum_e w_e x_e \quad\text{s.t.}\quad \sum_{e\ni v} x_e = 2 \;\;\forall v, \qquad
    \sum_{e\subseteq S} x_e \le |S|-1 \;\;\forall S \subset V,\ 2\le|S|\le|V|-1 .$$

    The subtour-elimination constraints are exponentially many, so none is in the initial
    model: whenever SCIP finds an integer solution, its connected components are computed
    and, if there is more than one, the violated cut for each component is added **lazily**
    (MathOpt callback, GSCIP backend). `solve_tsp` also separates them on the root LP first.
    The baselines prove nothing: nearest neighbour walks to the closest unvisited standpoint;
    OR-Tools' routing solver runs guided local search for a time limit.
    """,
        SCIP_NOTE,
    ),
    code("""
    exact = solve_tsp(D, closed=True)
    lazy_only = solve_tsp(D, closed=True, root_cuts=False)  # every subtour cut added lazily
    nn = nearest_neighbour_tour(D, closed=True)
    gls = ortools_routing_tour(D, closed=True, time_limit_s=1.0)
    print("method                      length (m)  status     bound (m)  seconds  subtour cuts")
    for label, r in [("DFJ (root LP + lazy cuts)", exact), ("DFJ (lazy cuts only)", lazy_only),
                     ("nearest neighbour", nn), ("OR-Tools GLS, 1 s", gls)]:
        assert not check_tour(D, r.order, closed=True, length=r.length)  # independent check
        print(f"{label:26s} {r.length:10.1f}   {r.status:9s} {r.bound:9.1f}  {r.seconds:7.3f}"
              f"  {r.cuts if r.method.startswith('dfj') else '-':>6}")
    print(f"\\n{exact.edges} edge variables; nearest neighbour is "
          f"{100 * (nn.length / exact.length - 1):.1f} % longer than the proven optimum")
    """),
    md(r"""
    ## Brute-force check on 7 points

    For 7 standpoints there are only $6!/2 = 360$ different closed loops and $7!/2 = 2520$
    open paths: try them all and compare with `solve_tsp` (closed loop, and open path solved
    exactly with a dummy depot).
    """),
    code("""
    D7 = D[:7, :7]
    rest = np.array(list(itertools.permutations(range(1, 7))))
    loops = np.hstack([np.zeros((len(rest), 1), int), rest])
    loop_len = D7[loops, np.roll(loops, -1, axis=1)].sum(axis=1)
    paths = np.array(list(itertools.permutations(range(7))))
    path_len = D7[paths[:, :-1], paths[:, 1:]].sum(axis=1)

    loop = solve_tsp(D7, closed=True)
    path = solve_tsp(D7, closed=False)
    print(f"closed loop: brute force {loop_len.min():.3f} m, DFJ {loop.length:.3f} m "
          f"({loop.status})")
    print(f"open path  : brute force {path_len.min():.3f} m, DFJ {path.length:.3f} m "
          f"({path.status})")
    assert abs(loop_len.min() - loop.length) < 1e-6 and abs(path_len.min() - path.length) < 1e-6
    """),
    md(r"""
    ## The route to walk

    `planner.route.route.plan_route` puts it together: walking distances, the exact TSP, and the
    legs' shortest walks concatenated into the **polyline** the robot drives. Every move of
    the walking graph keeps clearance, so the polyline never cuts a building corner or enters
    the construction site.
    """),
    code("""
    route = plan_route(cands, pts, closed=True)
    line = shapely.LineString(route.polyline)
    print(f"closed route: {route.length_m:.1f} m ({route.status}), order {route.order.tolist()}")
    print("polyline stays in the free space:", bool(cands.free.buffer(1e-6).covers(line)))
    open_route = plan_route(cands, pts, closed=False, start=int(route.order[0]))
    print(f"open path from the same start: {open_route.length_m:.1f} m ({open_route.status})")

    fig, ax = plt.subplots(figsize=(10, 7))
    draw_site(ax, block, origin)
    poly = route.polyline - origin
    ax.plot(*poly.T, "-", color="tab:blue", lw=2)
    mids = 0.5 * (poly[1:] + poly[:-1])
    dirs = poly[1:] - poly[:-1]
    long_ = np.hypot(*dirs.T) > 6
    ax.quiver(*mids[long_].T, *dirs[long_].T, color="tab:blue", angles="xy", pivot="mid",
              scale=1, scale_units="xy", width=0.004, headwidth=4, minlength=0)
    for rank, k in enumerate(route.order):
        q = pts[k] - origin
        ax.plot(*q, "o", color="tab:red", ms=11, mec="k")
        ax.annotate(str(rank), q, ha="center", va="center", color="w", fontsize=8)
    ax.set_title(f"Optimal closed route: {route.length_m:.1f} m (numbers: visiting order)");
    """),
    md(r"""
    ## Summary

    * Distances are **walking** distances on the octilinear grid, not straight lines: legs
      go around buildings and restricted areas.
    * The DFJ ILP with lazy subtour cuts solves these sizes exactly in a fraction of a second
      and proves it (bound = length); nearest neighbour is only a heuristic, and OR-Tools'
      local search may well find the optimum but proves nothing.
    * Brute force on 7 points agrees with the exact solver, for loops and open paths.
    """),
]

NOTEBOOKS: dict[str, list[Cell]] = {
    "01_art_gallery_visibility": NB01,
    "02_set_cover": NB02,
    "03_connectivity": NB03,
    "04_route_tsp": NB04,
}


def build(stem: str, cells: list[Cell]) -> NotebookNode:
    """The notebook ``stem`` as an nbformat v4 node: no outputs, stable cell ids.

    Parameters
    ----------
    stem : str
        File name without ``.ipynb``; used for the cell ids.
    cells : list of (kind, source)
        ``kind`` is ``"md"`` or ``"code"``.
    """
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    nb.metadata["language_info"] = {"name": "python"}
    prefix = stem.split("_")[0]
    for i, (kind, source) in enumerate(cells):
        make = nbformat.v4.new_markdown_cell if kind == "md" else nbformat.v4.new_code_cell
        cell = make(source)
        cell["id"] = f"nb{prefix}-{i:02d}"
        nb.cells.append(cell)
    nbformat.validate(nb)
    return nb


def build_all() -> dict[str, NotebookNode]:
    """Every notebook, keyed by its file name (``"01_art_gallery_visibility.ipynb"``, ...)."""
    return {f"{stem}.ipynb": build(stem, cells) for stem, cells in NOTEBOOKS.items()}


def render(nb: NotebookNode) -> str:
    """The exact text written to disk for a notebook."""
    return nbformat.writes(nb) + "\n"


def main() -> int:
    """Write every notebook next to this script; print which ones changed."""
    for name, nb in build_all().items():
        path = HERE / name
        text = render(nb)
        old = path.read_text(encoding="utf-8") if path.exists() else None
        if old != text:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.name} ({len(nb.cells)} cells)")
        else:
            print(f"{path.name} unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
