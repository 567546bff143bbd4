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
# # 3 · Registrability: connected standpoint networks
#
# A stop-and-go scanner records one cloud per standpoint, and the clouds have to be
# **registered** into one model. Without targets, registration is ICP (iterative closest
# point): it aligns two clouds by their common surface, so two scans can only be registered
# if they share enough wall — at least `min_overlap_m` of scanned wall length. This defines
# the **overlap graph** $G$: an edge $\{u,v\}$ when standpoints $u$ and $v$ share at least
# `min_overlap_m`. Every scan can be chained to every other one exactly when the chosen
# standpoints induce a **connected** subgraph of $G$.
#
# This notebook shows that the plain cover is not registrable, that the square needs 3
# connected standpoints at 10 m overlap, that 25 m is infeasible (and how the planner says
# so), and compares the two MILP formulations of connectivity.

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from nbplot import SAMPLES, draw_network, draw_site, use_style
from shapely.geometry import box

from planner.coverage.pieces import cover_problem
from planner.network.milp import NetworkOptions, check_solution, solve_network
from planner.params import PlanParameters
from planner.plan import Plan
from planner.pipeline import make_plan, prepare
from planner.plan.evaluate import evaluate_standpoints
from planner.site.model import load_site, site_from_metric

use_style()

# %% [markdown]
# ## The plain cover is not registrable
#
# The optimal plain cover of the square (notebook 2) uses two standpoints at opposite
# corners. Each scans two walls, and they scan **different** walls: they share nothing, so
# ICP has nothing to align.
#
# *SCIP may print two harmless `ERROR` lines about event handlers below a cell: a known quirk of this OR-Tools build (see `shared/notes/method.md`), not a failure.*

# %%
square = load_site(SAMPLES / "square.geojson")
origin = np.round(square.walls.start.min(axis=0), -1)
base = PlanParameters(min_overlap_m=10.0)
prep = prepare(square, base)  # geometry does not depend on min_overlap_m: reuse it below

plain = make_plan(square, base.replace(connectivity=False), prepared=prep, route=False)
xy_plain = Plan.from_dict(plain.plan).xy
ev = evaluate_standpoints(square, base, prep.coverage, xy_plain)
print(f"plain cover: {len(xy_plain)} standpoints, shared wall length "
      f"{ev.overlap_m[0, 1]:.2f} m, {len(ev.components)} separate groups in the overlap graph")
assert len(xy_plain) == 2 and len(ev.components) == 2

# %% [markdown]
# ## Connected at 10 m: 3 standpoints
#
# With `min_overlap_m = 10`, two standpoints are no longer enough: to share 10 m they must
# both scan part of one wall, and then together they see at most 3 of the 4 walls. Three
# suffice, e.g. a chain of corner standpoints in which neighbours share a whole wall.

# %%
conn10 = make_plan(square, base, prepared=prep, route=False)
p10 = conn10.plan
xy10 = Plan.from_dict(p10).xy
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

# %% [markdown]
# ## At 25 m it is infeasible — and the planner says why
#
# Every standpoint sees at most two (adjacent) walls (notebook 2). A network that scans all
# four walls contains standpoints that see different sets of walls, and if it is connected,
# some overlap edge joins two such standpoints; they share at most one wall, at most 20 m.
# So no network that scans every wall is registrable above 20 m. The planner does not hand
# back a disconnected plan: it answers `infeasible`, lists the **wall groups** that cannot
# be linked (each can be scanned by one registrable network, no network scans two of them)
# and reports the largest connectable overlap.

# %%
conn25 = make_plan(square, base.replace(min_overlap_m=25.0), prepared=prep, route=False)
s25 = conn25.plan["solver"]
print("status:", s25["status"], "| standpoints:", conn25.plan["standpoints"])
print("largest connectable min_overlap_m:", s25["max_connectable_overlap_m"], "m\n")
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

# %%
print("min_overlap_m      standpoints")
print(f"  (no connectivity)  {plain.plan['solver']['objective']}")
for L in [1.0, 10.0, 19.9, 20.5, 25.0]:
    r = make_plan(square, base.replace(min_overlap_m=L), prepared=prep, route=False)
    s = r.plan["solver"]
    answer = s["objective"] if s["status"] != "infeasible" else "infeasible"
    print(f"  {L:5.1f}              {answer}")

# %% [markdown]
# ## Two formulations of connectivity
#
# `planner.network.milp` writes both out in its module docstring (numbers refer to it). With
# candidates $V$, overlap edges $E$ and neighbourhoods $N(u)$:
#
# * **Flow** (Shirabe 2005, as in the paper): one root $y_p$ among the scanners of the
#   rarest piece (6), flows $f_{uv}\ge 0$ on both directions of every edge; the root emits
#   up to $M-1$ units, every other chosen node absorbs one (7), and flow may only enter
#   chosen nodes (8). Polynomial size: about $|V| + 2|E|$ variables.
# * **Cuts**: no extra variables; node-separator inequalities
#   $x_u + x_v - 1 \le \sum_{s\in S} x_s$ for a separator $S$ of $u$ and $v$ (10) (and their
#   anchored form (9)) are added **lazily** in a SCIP callback, only when an integer
#   solution is disconnected (and as user cuts on fractional LP points).
#
# Both are exact; they differ in model size and speed. A small two-building site shows
# the price of registrability, too: compare with the plain cover. (The table asks the MILP
# alone, `exact_search=False`; by default a plan of at most 9 standpoints is first handed to
# an exact branch-and-bound, `planner.network.kcover`, which asks "is there a connected
# cover of one fewer?" and usually answers in milliseconds: the last line.)

# %%
two = site_from_metric([box(0, 0, 30, 12), box(0, 24, 30, 36)], boundary=box(-15, -15, 45, 51),
                       name="two buildings")
p2 = PlanParameters(min_overlap_m=10.0)
prob2 = cover_problem(prepare(two, p2).coverage, p2, n_walls=len(two.walls))
print(f"{prob2.n_candidates} candidates, {len(prob2.targets)} target pieces, "
      f"{len(prob2.edges())} overlap edges (>= {p2.min_overlap_m:g} m)\n")
print("model   standpoints  status    seconds  variables  constraints  lazy cuts  user cuts")
nets = {}
for conn, model in [(False, "cuts"), (True, "flow"), (True, "cuts")]:
    net = solve_network(prob2, NetworkOptions(connectivity=conn, connectivity_model=model,
                                              time_limit_s=20, exact_search=False))
    assert not check_solution(prob2, net.chosen, connectivity=conn)  # independent re-check
    nets[(conn, model)] = net
    ms = net.model_size
    print(f"{net.solved_by:7s} {net.objective:8d}     {net.status:9s} {net.seconds:6.2f}  "
          f"{ms.get('variables', '-'):>9}  {ms.get('constraints', '-'):>11}  "
          f"{ms.get('lazy_cuts', '-'):>9}  {ms.get('user_cuts', '-'):>9}")
print(f"\ngreedy baseline with connectivity: {nets[(True, 'cuts')].greedy_count} standpoints")
assert nets[(True, "flow")].objective == nets[(True, "cuts")].objective == 6  # both exact
assert nets[(False, "cuts")].objective == 4
default = solve_network(prob2, NetworkOptions(time_limit_s=20))  # the exact small-k search first
print(f"default: {default.objective} standpoints, {default.status} in {default.seconds:.2f} s "
      f"(by {default.solved_by!r}, {default.model_size.get('kcover_nodes', 0)} search nodes)")
assert default.objective == 6 and default.status == "optimal"

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
for ax, key, title in [(axes[0], (False, "cuts"), "plain cover"),
                       (axes[1], (True, "cuts"), "connected, min_overlap_m = 10")]:
    xy = prob2.xy[nets[key].chosen]
    ev = evaluate_standpoints(two, p2, prepare(two, p2).coverage, xy)
    edges = [{"a": int(a), "b": int(b), "overlap_m": ev.overlap_m[a, b]} for a, b in ev.edges]
    draw_site(ax, two, np.zeros(2))
    draw_network(ax, xy, edges, np.zeros(2), labels=False)
    ax.set_title(f"{title}: {len(xy)} standpoints, {len(ev.components)} group(s)")

# %% [markdown]
# ## Summary
#
# * Registrability = connectivity of the chosen standpoints in the overlap graph; the plain
#   optimum is usually not registrable (on the square its two scans share nothing).
# * Connectivity costs standpoints (square: 2 → 3 at 10 m; two buildings: 4 → 6) and can be
#   impossible: the square cannot be linked above 20 m. The planner then returns
#   `infeasible` with the unlinkable wall groups and the largest connectable overlap.
# * Flow and lazy-cut formulations give the same optimum; the cut model is far smaller.
