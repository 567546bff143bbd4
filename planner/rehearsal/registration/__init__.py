"""Registration of station scans along the plan's overlap edges (ICP + pose graph).

The paper registers its scans pairwise with ICP along the planned network; the plan's overlap
edges (two standpoints that scan at least ``min_overlap_m`` of common wall) are the pairs that
are expected to register. This module does that, and measures how well each pair's geometry
actually constrains the alignment (overlap length is only the planner's proxy).

Preprocessing (per scan, once)
------------------------------
(P1) Voxel down-sampling to the finest voxel; the covariance of the points in each cubic
     cell of size ``normal_cells_m[0]`` (then coarser sizes for the points still without a
     normal; O(n) sums, no neighbour search); the normal is the covariance's smallest
     eigenvector, oriented towards the scanner (the station frame's origin).
(P2) Only *planar* cells count: at least 6 points and eigenvalues l0 <= l1 <= l2 with
     l1 > PLANAR_RATIO l2 (not a line: the far ground rings of a panoramic scan and the
     columns on grazing walls give line-shaped neighbourhoods whose normal is arbitrary) and
     l0 < PLANAR_RATIO l1 (flat). Points in no planar cell (corners, edges, clutter) are
     dropped.
(P3) Coarser levels take one point per voxel (with its own normal).

Pairwise ICP (point-to-plane, degeneracy-aware; b onto a)
--------------------------------------------------------
(I1) Correspondences: the nearest target point within the level's ``max_correspondence_m``
     whose normal agrees with the (rotated) source normal, cos > NORMAL_AGREEMENT (signed
     for station scans, so the two faces of a thin wall never match). The plane of a pair has
     the mean of both normals (symmetric point-to-plane, more accurate on sparse scans).
(I2) Residuals ``r_i = n_i . (p_i - q_i)`` with Cauchy weights ``1 / (1 + (r_i / k)^2)``;
     ``k`` is three robust standard deviations of the residuals (1.4826 * their median
     absolute value), clipped to [MIN_KERNEL_M, a third of the level's distance].
(I3) Gauss-Newton on the normalised normal matrix ``H = mean w_i J_i^T J_i``, ``J_i = [(p_i
     - c) x n_i / L, n_i]`` (c the centroid, L the RMS radius of the matches), solved only in
     eigen-directions with eigenvalue > DEGENERATE_RATIO * largest: a direction the shared
     geometry does not constrain keeps its initial value instead of drifting (open3d's own
     point-to-plane ICP solves the singular system and can jump kilometres).
(I4) Update ``T <- exp(step) T``, until the step is below 1e-7 rad and 10 um.
(I5) Reported: ``fitness`` (share of the source's finest-level points with an *inlier*
     correspondence, |r| <= ``inlier_distance_m``) and ``inlier_rmse_m`` (RMS point-to-plane
     residual of the inliers, metres); the constraint analysis and the pose graph use the
     inliers.
(G)  Without an initial pose of a or b: FPFH features (open3d) + RANSAC give a start. Station
     scans are levelled (z up), so the RANSAC searches x, y, z and heading only, from two
     correspondences per hypothesis, on keypoints off the ground. On the extruded (LoD1)
     scenes FPFH matches are rarely right (measured: 0-4 of ~400 mutual matches on the campus
     pairs, all walls flat and alike), so an exhaustive levelled search (heading sweep with
     FFT cross-correlation of wall-point occupancy images, :func:`_levelled_search`) adds its
     best hypotheses; the candidate whose coarsest-level ICP ends with the highest fitness is
     refined. :func:`register_pair` uses open3d's general 6-degree-of-freedom RANSAC.

Network
-------
(R1)-(R2) Preprocess, then ICP along every edge from ``inv(P_a) @ P_b`` (initial poses) or (G).
(R3) An edge **fails** when ``fitness < min_fitness``, ``inlier_rmse_m > max_rmse_m``, or the ICP
     moved the start by more than ``max_correction_m`` / ``max_correction_deg``. Failed edges
     are left out. Stations are grouped into connected components of the remaining edges; only
     the anchor's component is registered, and a station with no edge to it is reported as
     *not registrable* and is not merged.
(R4) Pose graph per component, the anchor held fixed, node poses started along a
     maximum-fitness spanning tree. Each edge's information matrix is its weighted
     point-to-plane normal matrix, so a direction the shared geometry does not constrain gets
     no weight. Back end (``RegistrationOptions.pose_graph``, :mod:`.posegraph`): open3d's
     ``PoseGraph`` + ``global_optimization`` (Levenberg-Marquardt; default), the information
     moved into the frame of open3d's residual and a 1e-9 ridge added; ``"open3d-loops"``
     marks the edges off the spanning tree as loop closures open3d's line process may prune;
     ``"lm"`` is our own Levenberg-Marquardt (:func:`.posegraph.optimise_pose_graph`).
(R4') An edge whose ICP result the optimised network contradicts by more than
     ``max_graph_residual_m`` (RMS motion of its matched points) converged to a wrong alignment
     (e.g. turned by 90 degrees between orthogonal walls): the worst such edge is marked
     ``inconsistent`` and dropped, and (R3)-(R4) are repeated. A direction no edge constrains
     stays near its start: the ridge (open3d) or a weak prior towards the start poses (lm).
(R5) Per station the optimised pose and, when the true pose is known (simulation), its error;
     per edge, the disagreement between its ICP result and the optimised poses.
(R6) Per station a status -- ``registered``, ``weakly constrained``, ``inconsistent`` or ``not
     registered`` -- from the network's predicted pose uncertainty, loop checks, the distance
     to a model and (simulation) the true error (:mod:`.assess`); the headline says
     "registered" only when every station is (:mod:`.report`).

Constraint strength of an edge
------------------------------
The eigenvalues of H at the solution (I3, unweighted) lie in [0, 1] (trace <= 2); the smallest
and its eigenvector are the weakest constrained combination of motion. The 3x3 translation
block ``mean n_i n_i^T`` (trace 1) says which **sliding direction** is weak: two scans sharing
one flat facade and some ground leave the slide along the facade unconstrained (eigenvalue ~0,
eigenvector along the facade), while two walls at a corner and the ground constrain every
direction (1/3 each at best). The rotation with the translation free is the Schur complement
of H (:func:`~planner.rehearsal.registration.se3.rotation_constraint`, as a share of points at
the scan's range). An edge whose smallest translation or rotation eigenvalue is below
``weak_eigenvalue`` is reported ``weak``.

Frames
------
Poses are 4x4 station -> world matrices; world = CRS minus the scan set's ``origin`` (metres).
Edge transforms map station b's coordinates into station a's (``T_ab = inv(P_a) @ P_b``).
"""

from planner.rehearsal.registration.options import (
    DEGENERATE_RATIO,
    EDGE_FAILED,
    EDGE_INCONSISTENT,
    EDGE_OK,
    EDGE_WEAK,
    MIN_KERNEL_M,
    NORMAL_AGREEMENT,
    PLANAR_RATIO,
    STATION_INCONSISTENT,
    STATION_NOT_REGISTERED,
    STATION_REGISTERED,
    STATION_STATUSES,
    STATION_WEAK,
    RegistrationOptions,
)
from planner.rehearsal.registration.posegraph import (
    optimise_pose_graph,
    optimise_pose_graph_open3d,
    pose_graph_cost,
)
from planner.rehearsal.registration.register import (
    register_pair,
    register_scans,
    registered_cloud,
    write_report,
)
from planner.rehearsal.registration.results import (
    EdgeResults,
    PairResult,
    RegistrationResult,
    StationResults,
)
from planner.rehearsal.registration.scans import (
    ScanSet,
    edges_from_plan,
    load_scan_dir,
    scan_set_from_simulation,
    standpoints_from_plan,
)
from planner.rehearsal.registration.se3 import (
    constraint_matrix,
    horizontal_spread,
    pose_difference,
    rotation_constraint,
)

__all__ = [
    "DEGENERATE_RATIO",
    "EDGE_FAILED",
    "EDGE_INCONSISTENT",
    "EDGE_OK",
    "EDGE_WEAK",
    "MIN_KERNEL_M",
    "NORMAL_AGREEMENT",
    "PLANAR_RATIO",
    "STATION_INCONSISTENT",
    "STATION_NOT_REGISTERED",
    "STATION_REGISTERED",
    "STATION_STATUSES",
    "STATION_WEAK",
    "EdgeResults",
    "PairResult",
    "RegistrationOptions",
    "RegistrationResult",
    "ScanSet",
    "StationResults",
    "constraint_matrix",
    "edges_from_plan",
    "horizontal_spread",
    "load_scan_dir",
    "optimise_pose_graph",
    "optimise_pose_graph_open3d",
    "pose_difference",
    "pose_graph_cost",
    "register_pair",
    "register_scans",
    "registered_cloud",
    "rotation_constraint",
    "scan_set_from_simulation",
    "standpoints_from_plan",
    "write_report",
]
