# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.6
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 1 · The art gallery problem for a laser scanner
#
# The classic *art gallery problem* asks for the fewest guards that together see every wall
# of a gallery. Stop-and-go laser scanning asks the same question outdoors: where must a
# panoramic scanner stop so that every facade is scanned? A scanner is not an ideal guard:
#
# * it only measures between a **minimum and a maximum range** (`min_range_m`, `max_range_m`),
# * it needs a **good incidence angle**: beams more than `max_incidence_deg` off the wall's
#   normal graze the wall and are useless,
# * buildings (and obstacles) **occlude** each other.
#
# This notebook computes, for one standpoint, the *exact* part of every wall it scans (a few
# intervals per wall, no sampling), checks it against brute-force ray sampling, and then cuts
# the walls into the **pieces** on which the set of scanning standpoints is constant — the
# step that turns the continuous problem into a finite set cover (notebook 2).

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
import shapely
from matplotlib.collections import LineCollection
from nbplot import SAMPLES, draw_site, use_style, wall_points
from shapely.geometry import box

from planner.coverage.grid import build_candidates
from planner.coverage.pieces import build_coverage
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.site.model import load_site, site_from_metric
from planner.coverage.reference import sampled_visibility  # the ray-sampling test oracle

use_style()

# %% [markdown]
# ## Walls and outward normals
#
# The walls are the edges of the **union** of the building footprints (a wall shared by two
# touching buildings is not a wall). Every wall edge is oriented with the building on its
# left, so its outward unit normal $n$ points to the right, away from the material. A
# scanner can only see a wall from its outer side.
#
# The teaching site `square.geojson` is one 20 m × 20 m building. Coordinates are in the UTM
# zone of the site; we draw them relative to a local origin.

# %%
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

# %% [markdown]
# ## The exact scanned interval of one standpoint
#
# Take a standpoint $p$ and a straight wall with start $a$, unit direction $d$, outward normal
# $n$ and length $L$. Measure positions on the wall by arc length $t\in[0, L]$ and let
#
# * $d_\perp = (p-a)\cdot n$ — the perpendicular distance ($p$ must be on the outer side:
#   $d_\perp > 0$),
# * $t_\perp = (p-a)\cdot d$ — the foot of the perpendicular.
#
# The wall point at $t$ is at distance $\sqrt{d_\perp^2 + (t-t_\perp)^2}$, and its beam makes
# the angle $\arctan(|t-t_\perp|/d_\perp)$ with the normal. So every scanner constraint is an
# interval in $t$:
#
# 1. **incidence cone**: $|t - t_\perp| \le d_\perp \tan\alpha$, $\alpha$ = `max_incidence_deg`;
# 2. **range annulus**:
#    $\sqrt{d_{min}^2 - d_\perp^2} \le |t-t_\perp| \le \sqrt{d_{max}^2 - d_\perp^2}$
#    (the inner part only matters when $d_\perp < d_{min}$: then it cuts a hole and leaves
#    two intervals);
# 3. the wall itself: $0 \le t \le L$.
#
# Below we compute these intervals by hand for three standpoints of a *short-range* scanner
# ($d_{max}$ = 20 m, so that the range limit shows; $d_{min}$ = 1 m, $\alpha$ = 70°) and
# compare them with `planner.coverage.visibility.compute_visibility`. (A single convex building cannot
# occlude its own front walls, so occlusion plays no role yet.) Standpoint C stands only
# 0.6 m from the north wall — closer than a real standpoint may (clearance), but it shows the
# range hole.

# %%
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

# %%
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

# %% [markdown]
# A is limited by the **incidence cone** (the dotted rays to the far ends of its intervals
# make 70° with the normals), B by the **range** (the far ends of its intervals lie on the
# dashed 20 m circle), and C, too close to the wall, scans two short pieces on either side
# of the 1 m **range hole**.
#
# ## Occlusion: shadows are central projections
#
# Now a small site with two buildings, built directly in metres with
# `planner.site.model.site_from_metric`: a long hall and a kiosk in front of it. Seen from $p$, the
# kiosk hides the part of the hall's facade that lies behind it: the **central projection**
# of the kiosk from $p$ onto the facade's line. For a convex occluder the shadow runs between
# the projections of its two extreme corners, so it is again an interval, and the scanned
# set is the allowed interval minus the union of all shadows — exact interval arithmetic.

# %%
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

# %%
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

# %% [markdown]
# ## Check: brute-force ray sampling
#
# `planner/coverage/reference.py`, a slow test oracle, shares no code with the exact kernel:
# it samples every wall densely and tests each sample point on its own (front side, incidence, range, and a shapely
# `intersects` between the straight ray and every building). Both answer the same yes/no
# question at every sample point, so they must agree at every sample — a disagreement could
# only be a sample lying (up to round-off) on an interval end. Sampling locates the interval
# ends only to one sample step; the exact method has no step at all. We test the standpoints
# above plus 20 random points on the two-building site.

# %%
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

# %%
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

# %% [markdown]
# ## Critical points and pieces
#
# Do this for **every** candidate standpoint (the grid of notebook 2, step `grid_step_m`):
# the end points of all scanned intervals on a wall are its **critical points**. Between two
# consecutive critical points the set of candidates that scan the wall does not change, so
# one representative per such **piece** is enough: a set of standpoints that scans every
# piece scans the whole continuous wall. Pieces scanned by exactly the same candidates are
# merged into **groups** (their lengths add): the columns of the set-cover matrix.
# `planner.coverage.pieces.build_coverage` does all of this with one sweep per wall.

# %%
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

# %%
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

# %% [markdown]
# ## Summary
#
# * A standpoint scans a straight wall in at most a few **exact intervals**: incidence cone
#   $|t-t_\perp| \le d_\perp\tan\alpha$, range annulus, wall extent, minus the central
#   projections (shadows) of the occluders.
# * Brute-force ray sampling agrees at every sample point; it only locates the interval ends
#   to one sample step, while the exact intervals need no step.
# * The interval ends of all candidates cut the walls into **pieces** with constant candidate
#   sets; covering one point per piece covers the walls. Notebook 2 chooses the fewest
#   standpoints that cover all pieces.
