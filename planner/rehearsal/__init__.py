"""Stage 6 — 3D rehearsal (needs open3d and trimesh; never imported by the planning pipeline).

Extruded site meshes (:mod:`~planner.rehearsal.mesh3d`), CityGML/CityJSON
(:mod:`~planner.rehearsal.citygml`), point clouds (:mod:`~planner.rehearsal.clouds`; files:
:mod:`~planner.rehearsal.cloud_io`, PLY through :mod:`~planner.rehearsal.ply`),
simulated scans (:mod:`~planner.rehearsal.scanner`), registration
(:mod:`~planner.rehearsal.registration`) and cloud-to-model comparison
(:mod:`~planner.rehearsal.compare`).
"""
