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
# # 5 · What if? The live workbench inside the notebook
#
# The workbench (`python -m workbench`) is a 3D app in the browser: sliders for every
# parameter, standpoints to drag, the plan redrawn as you go. `workbench.Workbench` runs the
# same app from a notebook and shows it inline, and every control is also reachable from
# code: read the plan, change parameters, move standpoints — the app on screen follows, and
# whatever you do in the app is what the code reads back.
#
# The server keeps running after the cell that created it (until `wb.close()` or the end of
# the kernel), so you can switch between the app and the code at will.
#
# *SCIP may print two harmless `ERROR` lines about event handlers below a cell: a known quirk
# of this OR-Tools build (see `shared/notes/method.md`), not a failure.*

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
from nbplot import draw_plan, use_style

from planner.errors import InfeasibleError
from planner.plan import Plan
from workbench import Workbench

use_style()

# %% [markdown]
# ## Start it
#
# `Workbench(site)` loads the site, serves the app on a free port of this machine and plans
# the site with the paper's parameters (the call waits for the first plan). `wb.show()` puts
# the live app below the cell; drag the view, click a standpoint, move a slider.

# %%
wb = Workbench("sample_sites/campus.geojson")
wb.show()
print(wb.url)


# %% [markdown]
# ## Read the plan
#
# `wb.plan` is the plan on screen in the plan format (the same JSON as `planner plan` writes),
# `wb.params` the parameters it was asked for, and `wb.standpoints` the standpoints as a
# `(k, 2)` array in the site's metric CRS.

# %%
def summary(plan):
    """One line per plan: standpoints, route, solver status."""
    p = Plan.from_dict(plan)  # the typed, validated plan
    route_m = sum(r.length_m for r in p.routes)
    return f"{p.n_standpoints} standpoints, route {route_m:.1f} m, {p.status}"


site = wb.site
origin = np.round(site.boundary.centroid.coords[0], -1)
base = wb.plan
print("parameters:", wb.params)
print("plan:", summary(base))
print("standpoints (x, y in", site.crs + "):")
print(np.round(wb.standpoints, 1))
assert base["solver"]["status"] == "optimal" and len(wb.standpoints) == 6

fig, ax = plt.subplots(figsize=(7, 6))
draw_plan(ax, site, base, origin, title=f"min_overlap_m = 50: {summary(base)}")

# %% [markdown]
# ## Edit the plan from code
#
# Assigning `wb.standpoints` is what dragging does in the app: coverage, overlap edges and the
# route are recomputed at once, and `wb.plan` becomes the *checked* edited set (status
# `given`, with its coverage). Here one standpoint moves 8 m east; the next `set_params`
# re-plans and replaces the edited set.

# %%
moved = wb.standpoints
moved[0] += [8.0, 0.0]
wb.standpoints = moved
edited = wb.plan
cov = edited["coverage"]
print(f"edited plan: {summary(edited)}, coverage {cov['coverage_pct']:.1f} % of the "
      f"observable walls, {len(edited['overlap_edges'])} overlap edges")
assert edited["solver"]["status"] == "given"

fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
draw_plan(axes[0], site, base, origin, title=f"planner: {summary(base)}")
draw_plan(axes[1], site, edited, origin, title=f"standpoint 0 moved: {cov['coverage_pct']:.1f} %")

# %% [markdown]
# ## What if the scans only need 30 m of shared wall?
#
# `wb.set_params(...)` moves the sliders as a user would and waits for the new plan. A smaller
# required overlap lets standpoints spread out: fewer may suffice, or the same number on a
# shorter route.

# %%
p30 = wb.set_params(min_overlap_m=30.0)
print("min_overlap_m = 30:", summary(p30))
print("the slider shows", wb.app.gui.params["min_overlap_m"].value)
assert len(p30["standpoints"]) <= len(base["standpoints"])

fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
draw_plan(axes[0], site, base, origin, title=f"50 m: {summary(base)}")
draw_plan(axes[1], site, p30, origin, title=f"30 m: {summary(p30)}")

# %% [markdown]
# ## A small sweep
#
# The same question for several values, and with the registrability requirement switched off
# altogether (`connectivity=False`: a plain cover; notebook 3 explains why such a plan cannot
# be registered).

# %%
rows = {50.0: base, 30.0: p30}
rows[40.0] = wb.set_params(min_overlap_m=40.0)
plain = wb.set_params(connectivity=False)
values = sorted(rows)
counts = [len(rows[v]["standpoints"]) for v in values]
lengths = [rows[v]["route"]["length_m"] for v in values]
for v, n, m in zip(values, counts, lengths, strict=True):
    print(f"min_overlap_m = {v:4.0f} m: {n} standpoints, route {m:.1f} m")
print(f"no connectivity    : {summary(plain)}")
assert len(plain["standpoints"]) <= min(counts)

fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(values, counts, "o-", label="connected")
ax.axhline(len(plain["standpoints"]), color="0.5", ls="--", label="no connectivity")
ax.set_xlabel("min_overlap_m (m)")
ax.set_ylabel("standpoints")
ax.set_ylim(0, max(counts) + 1)
ax.legend()
ax.set_title("Fewer standpoints when less overlap is required");

# %% [markdown]
# ## Asking for too much
#
# Above some overlap no chain of standpoints can share that much wall. The planner proves it
# and says the largest value that works; `set_params` raises `InfeasibleError` with that
# message, and the app keeps showing the previous plan.

# %%
largest = base["solver"]["max_connectable_overlap_m"]
print("largest connectable overlap on the campus:", largest, "m")
before = wb.standpoints
try:
    wb.set_params(connectivity=True, min_overlap_m=float(np.ceil(largest)) + 5.0)
except InfeasibleError as exc:
    print(str(exc).split(" Full message")[0])
else:
    raise AssertionError("expected no plan above the largest connectable overlap")
assert np.array_equal(wb.standpoints, before)  # the previous plan is still there

# %% [markdown]
# ## Done
#
# `wb.save_html("campus.html")` would write the 3D scene as it is now into one file that
# opens in any browser (no Python needed); `planner export PLAN --html` does the same for a
# plan file. `wb.close()` stops the server (ending the kernel does too).

# %%
wb.close()
print(wb)
