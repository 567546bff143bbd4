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
# # 4 · In which order? The route as a travelling-salesperson problem
#
# Once the standpoints are fixed, the robot has to visit them all — on foot, around the
# buildings, keeping `clearance_m` and staying out of restricted areas. This is a
# **travelling-salesperson problem (TSP)** on *walking* distances:
#
# 1. an **octilinear walking graph** on the candidate grid (`planner.coverage.grid`),
# 2. walking distances between the standpoints on it (`planner.route.walking`),
# 3. the exact TSP: Dantzig–Fulkerson–Johnson ILP with lazy subtour cuts (`planner.route.tsp`),
#    compared with nearest neighbour and OR-Tools' routing heuristic, and checked by brute
#    force on 7 points,
# 4. the route polyline actually to be walked (`planner.route.route`).
#
# We use the town block sample: 13 buildings, a closed courtyard and a restricted
# construction site.

# %%
# %matplotlib inline
import itertools

import matplotlib.pyplot as plt
import numpy as np
import shapely
from matplotlib.collections import LineCollection
from nbplot import SAMPLES, draw_site, polygon_patch, use_style

from planner.coverage.grid import build_candidates
from planner.params import PlanParameters
from planner.route.route import plan_route
from planner.route.tsp import check_tour, nearest_neighbour_tour, ortools_routing_tour, solve_tsp
from planner.route.walking import walking_distances
from planner.site.model import load_site

use_style()

# %% [markdown]
# ## The octilinear walking graph
#
# Candidates are the grid points $(i g, j g)$ in free space (boundary minus buildings and
# obstacles grown by `clearance_m`, minus restricted areas). Each is joined to its 8
# neighbours — horizontal, vertical and diagonal moves of length $g$ or $g\sqrt2$ — when the
# straight move stays in free space. Only the component the robot walks in is **reachable**;
# the closed courtyard is a pocket it cannot enter.

# %%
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

# %% [markdown]
# ## Walking distances
#
# We route through 20 standpoints spread over the reachable part of the block (chosen by
# farthest-point sampling so that the example is deterministic and fast; a real plan's
# standpoints come from notebooks 2–3). `walking_distances` runs one Dijkstra per
# standpoint on the walking graph and keeps the shortest-path trees, so every leg can be
# drawn. A walk is never shorter than the straight line, and around buildings it can be
# much longer.

# %%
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

# %% [markdown]
# ## The exact TSP: DFJ with lazy subtour cuts
#
# One binary $x_e$ per pair $e=\{u,v\}$ of standpoints, walking distance $w_e$:
#
# $$\min \sum_e w_e x_e \quad\text{s.t.}\quad \sum_{e\ni v} x_e = 2 \;\;\forall v, \qquad
# \sum_{e\subseteq S} x_e \le |S|-1 \;\;\forall S \subset V,\ 2\le|S|\le|V|-1 .$$
#
# The subtour-elimination constraints are exponentially many, so none is in the initial
# model: whenever SCIP finds an integer solution, its connected components are computed
# and, if there is more than one, the violated cut for each component is added **lazily**
# (MathOpt callback, GSCIP backend). `solve_tsp` also separates them on the root LP first.
# The baselines prove nothing: nearest neighbour walks to the closest unvisited standpoint;
# OR-Tools' routing solver runs guided local search for a time limit.
#
# *SCIP may print two harmless `ERROR` lines about event handlers below a cell: a known quirk of this OR-Tools build (see `shared/notes/method.md`), not a failure.*

# %%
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
print(f"\n{exact.edges} edge variables; nearest neighbour is "
      f"{100 * (nn.length / exact.length - 1):.1f} % longer than the proven optimum")

# %% [markdown]
# ## Brute-force check on 7 points
#
# For 7 standpoints there are only $6!/2 = 360$ different closed loops and $7!/2 = 2520$
# open paths: try them all and compare with `solve_tsp` (closed loop, and open path solved
# exactly with a dummy depot).

# %%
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

# %% [markdown]
# ## The route to walk
#
# `planner.route.route.plan_route` puts it together: walking distances, the exact TSP, and the
# legs' shortest walks concatenated into the **polyline** the robot drives. Every move of
# the walking graph keeps clearance, so the polyline never cuts a building corner or enters
# the construction site.

# %%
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

# %% [markdown]
# ## Summary
#
# * Distances are **walking** distances on the octilinear grid, not straight lines: legs
#   go around buildings and restricted areas.
# * The DFJ ILP with lazy subtour cuts solves these sizes exactly in a fraction of a second
#   and proves it (bound = length); nearest neighbour is only a heuristic, and OR-Tools'
#   local search may well find the optimum but proves nothing.
# * Brute force on 7 points agrees with the exact solver, for loops and open paths.
