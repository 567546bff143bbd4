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
# # 2 · Where to stop: the standpoint problem as a set cover
#
# Notebook 1 cut every wall into **pieces** $r$ such that each candidate standpoint $p$
# either scans a piece completely or not at all. Choosing standpoints is then a **set
# cover**: one binary variable $x_p$ per candidate ($x_p = 1$: stop there), and
#
# $$\min \sum_p x_p \quad\text{s.t.}\quad
#   \sum_{p \text{ scans } r} x_p \ge 1 \;\;\text{for every piece } r, \qquad x_p\in\{0,1\}.$$
#
# This notebook builds the coverage matrix, solves the square teaching case (exactly 2
# standpoints — and why), shows on a tiny hand-made matrix how the greedy heuristic can be
# far from optimal, and plans the campus sample without the registrability constraint
# (that is notebook 3).

# %%
# %matplotlib inline
import itertools
import time

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from nbplot import SAMPLES, draw_site, use_style, wall_points

from planner.coverage.pieces import cover_problem
from planner.coverage.visibility import compute_visibility
from planner.network.greedy import greedy_cover
from planner.network.milp import NetworkOptions, check_solution, solve_network
from planner.network.problem import problem_from_matrix
from planner.params import PlanParameters
from planner.plan import Plan
from planner.pipeline import make_plan, prepare
from planner.site.model import load_site

use_style()

# %% [markdown]
# ## The coverage matrix of the square
#
# `planner.pipeline.prepare` builds the candidate grid (1.5 m, at least `clearance_m` = 1 m
# from the building) and the exact coverage; `planner.coverage.pieces.cover_problem` turns it into
# the frozen MILP input: the boolean matrix `scan` (candidates × merged pieces). It also drops
# every candidate whose scanned set lies inside another candidate's (such a candidate is
# never needed — swap it for the bigger one; of several identical rows one is kept). On the
# square only four candidates survive, one per corner region, each scanning two whole walls.

# %%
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

# %% [markdown]
# ## Why the square needs exactly 2 standpoints
#
# A wall can only be scanned from its outer side, i.e. from the open half-plane beyond its
# line. For a rectangle, the outer half-planes of two **opposite** walls are disjoint (the
# building lies between them), so a standpoint outside a convex rectangular building sees
# **at most 2 walls** — one of each opposite pair. Four walls need at least $\lceil 4/2\rceil
# = 2$ standpoints. Two suffice: a standpoint on the diagonal beyond a corner, at distance $a$
# from both walls, sees the whole 20 m wall when $20 + a \le a\tan 70°$, i.e. $a \ge 11.5$ m.
# The map confirms it: no candidate scans more than 2 walls.

# %%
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

# %% [markdown]
# ## Greedy is not optimal: a hand-made instance
#
# The classic baseline (`planner.network.greedy.greedy_cover`) repeatedly takes the candidate that
# scans the most still-uncovered wall length. Here is a matrix on which it fails badly. Eight
# pieces form two rows of four columns with lengths 1, 2, 4, 8 m. Candidates `R0` and `R1`
# scan one row each (15 m); candidates `C0`–`C3` scan one column in both rows (2, 4, 8,
# 16 m). Greedy first takes `C3` (16 m > 15 m), then `C2` (8 m > 7 m), … and ends with 4
# standpoints; the optimum is `R0` + `R1`. With $k$ columns greedy needs $k$ — the
# logarithmic worst case of greedy set cover.

# %%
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

# %%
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

# %% [markdown]
# ## The campus sample, without connectivity
#
# `planner.pipeline.make_plan` runs the whole chain — grid, exact visibility, pieces,
# presolve, the MILP (SCIP through OR-Tools MathOpt) and an independent re-check of the
# result from fresh exact intervals. Here `connectivity=False` (plain cover) and a coarser
# 3 m grid keep the notebook fast; the command line uses the paper's 1.5 m grid
# (`.venv/bin/python -m planner plan sample_sites/campus.geojson --no-connectivity`).
#
# *SCIP may print two harmless `ERROR` lines about event handlers below a cell: a known quirk of this OR-Tools build (see `shared/notes/method.md`), not a failure.*

# %%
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

# %%
xy = Plan.from_dict(plan).xy  # the typed plan: standpoints as a (k, 2) array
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

# %% [markdown]
# ## Summary
#
# * The coverage matrix has one row per (undominated) candidate and one column per merged
#   wall piece; the plan is the smallest set of rows that covers every column.
# * On the square, geometry gives the lower bound (≤ 2 walls per standpoint) and the MILP
#   proves that 2 suffice.
# * Greedy can be arbitrarily worse than the optimum (here 4 vs 2; on the campus compare the
#   greedy baseline printed above); the MILP proves optimality with its bound.
# * Without registrability, neighbouring scans may share nothing — notebook 3 adds the
#   overlap constraint that ICP needs.
