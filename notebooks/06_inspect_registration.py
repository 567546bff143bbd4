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
# # 6 · Rehearse the survey: simulate, register, inspect
#
# A plan is only as good as the point cloud it gives. Before driving to the site we can
# rehearse the survey in software:
#
# 1. **simulate** one panoramic scan per standpoint by ray casting the extruded site (each in
#    the scanner's own frame, with an *initial pose* perturbed by 0.3 m and 2° as odometry
#    would give it),
# 2. **register** the scans pairwise with point-to-plane ICP along the plan's overlap edges,
#    then adjust all poses together in a pose graph,
# 3. **inspect** the registered cloud: per-station pose errors against the truth, per-edge
#    residuals, and the distance of every point to the building model.
#
# The campus plan (6 standpoints, paper parameters) registers to millimetres in this
# rehearsal, yet the status calls half of it *weakly constrained*: it hangs on one weak edge,
# and with another noise seed the same plan slides 0.67 m. The square's
# 3-standpoint plan is connected too, but every edge shares only one flat facade: ICP can
# slide along it, and the rehearsal shows it.

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
from nbplot import SAMPLES, draw_site, use_style

from planner.params import PlanParameters
from planner.plan import Plan
from planner.pipeline import make_plan
from planner.rehearsal.compare import compare
from planner.rehearsal.mesh3d import extrude_site
from planner.rehearsal.registration import (
    register_scans,
    registered_cloud,
    scan_set_from_simulation,
)
from planner.rehearsal.scanner import ScannerModel, simulate_scans
from planner.site.model import load_site

use_style()

# %% [markdown]
# ## The plan to rehearse
#
# The campus with the paper's parameters: the fewest standpoints that scan every observable
# wall and form a connected overlap graph (every edge: at least 50 m of shared wall).
#
# *SCIP may print two harmless `ERROR` lines about event handlers below a cell: a known quirk
# of this OR-Tools build (see `shared/notes/method.md`), not a failure.*

# %%
campus = load_site(SAMPLES / "campus.geojson")
params = PlanParameters()
plan = make_plan(campus, params, time_limit_s=60).plan
model = Plan.from_dict(plan)  # the typed plan: arrays of standpoints and edges
xy, edges, overlap = model.xy, model.edge_ids(), model.overlap_m
print(f"{len(xy)} standpoints ({plan['solver']['status']}), {len(edges)} overlap edges, "
      f"shared wall {overlap.min():.1f}–{overlap.max():.1f} m")
assert plan["solver"]["status"] == "optimal" and len(xy) == 6

# %% [markdown]
# ## Simulate the scans
#
# `extrude_site` turns the footprints into a 3D mesh (walls to their heights, roofs, ground);
# `simulate_scans` casts one ray per 0.5° of azimuth and elevation from the instrument height
# (1.5 m) with the planner's range and incidence limits and 2 mm range noise. A finer step
# (the scanner's real 0.1°–0.2°) gives denser clouds and the same conclusions.

# %%
mesh = extrude_site(campus)
scanner = ScannerModel.from_parameters(params, angular_step_deg=0.5)
ids = model.ids.tolist()
sim = simulate_scans(mesh, xy, station_ids=ids, scanner=scanner, seed=1)
scans = scan_set_from_simulation(sim)
points = [len(c) for c in scans.clouds]
print("points per station:", dict(zip(ids, points, strict=True)))
assert min(points) > 1000

# %% [markdown]
# ## Register along the overlap edges
#
# Each edge is registered by ICP from the two initial poses; the edge results then go into a
# pose graph with one station held at its true pose (the *anchor*: a real survey anchors to a
# control point). Per edge we get the ICP **fitness** (share of points with a partner), the
# **inlier RMSE**, and a status: `weak` when the shared geometry leaves a direction nearly
# unconstrained (a small eigenvalue of the point-to-plane normal matrix). In a network with
# cycles the other edges can make up for a weak one. A station whose *every* path to the anchor
# crosses a weak edge is reported `weakly constrained`, whatever its error in this one
# rehearsal: ICP along a barely fixed slide may stop in a wrong minimum where the edge looks
# strong (on this plan, noise seed 2 leaves stations 3–5 0.67 m off).

# %%
result = register_scans(scans, edges, overlap_m=overlap, anchor_pose="true")
e, s = result.edges, result.stations
print(f"registered {int(s.registered.sum())}/{len(s.registered)} stations "
      f"in {result.seconds:.1f} s")
print(" edge   overlap  fitness  inlier RMSE  status")
for k in range(len(e.a)):
    print(f"{e.a[k]:>2}–{e.b[k]:<2} {e.overlap_m[k]:8.1f} m {e.fitness[k]:8.2f} "
          f"{1000 * e.inlier_rmse_m[k]:9.1f} mm  {e.status[k]}")
print(result.headline)
for m in result.messages:
    print(" -", m)
weak_edges = [(int(e.a[k]), int(e.b[k])) for k in range(len(e.a)) if e.status[k] == "weak"]
assert s.registered.all() and set(e.status) <= {"ok", "weak"}
# the headline is "registered" only when no station hangs on weak edges alone
assert result.registrable == (not result.ids_with_status("weakly constrained"))

# %% [markdown]
# Stations behind the weak bridge are flagged even though this rehearsal happens to register
# them well (next cell). Planning with `--registrability geometry` (README, "Registrability
# you can trust") asks for shared walls and ground that pin the pose in every direction.

# %% [markdown]
# ## Station errors: odometry versus registration
#
# Each station's pose error against the true pose, before (the perturbed initial pose) and
# after registration. Note the logarithmic scale.

# %%
fig, ax = plt.subplots(figsize=(8, 4))
k = np.arange(len(s.station_id))
ax.bar(k - 0.2, s.initial_error_m * 1000, 0.4, label="initial (odometry)", color="0.6")
ax.bar(k + 0.2, np.maximum(s.error_m * 1000, 1e-3), 0.4, label="registered", color="tab:green")
ax.set_yscale("log")
ax.set_xticks(k, [f"station {i}" for i in s.station_id])
ax.set_ylabel("position error (mm)")
ax.legend()
ax.set_title("Registration removes the odometry error")
print(f"largest error after registration: {1000 * np.nanmax(s.error_m):.2f} mm, "
      f"{np.nanmax(s.error_deg):.4f}°")
assert np.nanmax(s.error_m) < 0.02

# %% [markdown]
# ## The registered cloud
#
# All stations' points in the site CRS, coloured by station (a random tenth of the points,
# seen from above), with the standpoints.

# %%
cloud = registered_cloud(scans, result)
rng = np.random.default_rng(0)
show = rng.choice(len(cloud), size=min(len(cloud), 60_000), replace=False)
origin = np.round(xy.mean(axis=0), -1)
fig, ax = plt.subplots(figsize=(8, 7))
draw_site(ax, campus, origin, walls=False)
station = np.asarray(cloud.fields["station"])[show]
ax.scatter(*(cloud.xyz[show, :2] - origin).T, c=station, cmap="tab10", s=0.3, vmin=0, vmax=9)
ax.plot(*(xy - origin).T, "o", color="k", ms=7)
for i, q in zip(ids, xy - origin, strict=True):
    ax.annotate(str(i), q, xytext=(4, 4), textcoords="offset points")
ax.set_title(f"Registered cloud: {len(cloud):,} points from {len(ids)} stations")

# %% [markdown]
# ## Distance to the building model
#
# `compare` measures every point's distance to the extruded site (the mesh the scans were
# simulated from). With 2 mm range noise and millimetre registration, nearly all points lie
# within a centimetre of the model: the paper's Figure 8 for a rehearsal.

# %%
cmp = compare(cloud, mesh)
st = cmp.stats
d_mm = 1000 * cmp.distances_m[cmp.counted]
fig, ax = plt.subplots(figsize=(7, 4))
ax.hist(d_mm, bins=np.linspace(0, 10, 51), color="tab:blue")
ax.set_xlabel("distance to the model (mm)")
ax.set_ylabel("points")
ax.set_title(f"median {1000 * st.median_m:.2f} mm, p99 {1000 * st.p99_m:.2f} mm")
print(f"median {1000 * st.median_m:.2f} mm, p90 {1000 * st.p90_m:.2f} mm, "
      f"p99 {1000 * st.p99_m:.2f} mm over {st.n:,} points")
assert st.p99_m < 0.02

# %% [markdown]
# ## When connected is not enough: the square
#
# The lone 20 m × 20 m building needs 3 standpoints at `min_overlap_m = 10`, linked in a
# chain; each edge shares one flat facade. A flat wall constrains the pose across it, not
# along it: ICP may slide, and the rehearsal flags the edges `weak`; the station errors
# along the facades stay as large as the odometry's, or grow.

# %%
square = load_site(SAMPLES / "square.geojson")
sq_params = PlanParameters(min_overlap_m=10.0)
sq_plan = make_plan(square, sq_params, time_limit_s=60).plan
sq_model = Plan.from_dict(sq_plan)
sq_xy, sq_edges = sq_model.xy, sq_model.edge_ids()
sq_sim = simulate_scans(
    extrude_site(square),
    sq_xy,
    station_ids=sq_model.ids.tolist(),
    scanner=ScannerModel.from_parameters(sq_params, angular_step_deg=0.5),
    seed=1,
)
sq_result = register_scans(scan_set_from_simulation(sq_sim), sq_edges, anchor_pose="true")
for k in range(len(sq_result.edges.a)):
    ev = sq_result.edges.translation_eigenvalues[k]
    print(f"edge {sq_result.edges.a[k]}–{sq_result.edges.b[k]}: {sq_result.edges.status[k]}, "
          f"translation eigenvalues {np.round(ev, 1).tolist()}")
errs = 1000 * sq_result.stations.error_m
print("station errors after registration (mm):", np.round(errs, 1).tolist())
for m in sq_result.messages:
    print("·", m)
assert "weak" in sq_result.edges.status
assert np.nanmax(errs) > 10 * 1000 * np.nanmax(s.error_m)  # far worse than the campus

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.bar([f"station {i}" for i in sq_result.stations.station_id], errs, color="tab:orange")
ax.set_ylabel("position error (mm)")
ax.set_title("Square: weak edges leave large errors along the facades");

# %% [markdown]
# ## Summary
#
# * The rehearsal closes the loop from plan to point cloud: simulate → register → compare.
# * The campus plan's 50 m overlaps register every station to well under a centimetre.
# * Overlap *length* is the paper's proxy for registrability; the geometry of the shared
#   walls is what ICP needs: the rehearsal measures it (`weak` edges). The workbench's
#   "Inspect" panel (`python -m workbench`, or `Workbench` in notebook 5) runs the same check
#   on the plan on screen.
