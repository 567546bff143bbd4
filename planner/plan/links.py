"""Does each link of a plan fix the pose ICP will solve for? The geometry of its shared walls.

The paper links two standpoints when they share ``min_overlap_m`` of scanned wall (criterion
``length``, the default). Length alone does not say whether ICP can align the two scans: two
scans that share only walls facing one way (one straight facade, or the two parallel facades
of a street canyon) can slide along them, and no amount of such wall fixes the height
(:mod:`planner.coverage.registrability`, eqs. (1)-(10)). This module rates **every link of a
plan** by that geometry, whatever criterion planned it, so a ``length`` plan says at planning
time which links are predicted to slide -- before anybody walks the route:

- ``constraint_m`` -- ``lambda_t`` of eq. (4): the shared wall length in the weaker direction
  (0 for walls facing one way), metres;
- ``rotation_m`` -- ``lambda_r`` of eq. (6): how well the shared walls fix the heading, metres;
- ``ground_m2`` -- ``A_uv`` of eq. (9): the observable ground both scan (fixes the height);
- ``pose_fixed`` -- the link passes (7) and (10) with the plan's ``min_constraint_m`` and
  ``min_ground_m2`` (under ``registrability: geometry`` every link of a plan does, by
  construction);
- ``slide_bearing_deg`` -- the least constrained slide direction of eq. (4) as a bearing,
  degrees clockwise from the CRS's grid north in ``[0, 180)`` (an axis: 0 = north-south).

*Rigid groups* are the connected components of the graph of the pose-fixing links: within a
group every scan is held by walls facing two ways and shared ground; between groups only
links predicted to slide. One group means the plan is predicted registrable as one rigid
network; more groups name where to add a standpoint (one that shares walls facing two ways
with both sides) or to place registration targets. This is a prediction from the site model:
real facades carry relief (windows, doors, edges) that flat model walls do not, so a link
predicted to slide may still register; ``planner register`` judges the real (or simulated)
scans afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from planner.coverage.registrability import pair_geometry, shared_ground_m2
from planner.coverage.visibility import Visibility
from planner.params import PlanParameters
from planner.site.model import Site

#: Tolerance of the thresholds, as in :meth:`planner.coverage.registrability.PairGeometry`.
TOL = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class LinkGeometry:
    """The shared-wall geometry of each link (overlap edge) of a plan.

    Attributes
    ----------
    constraint_m : ndarray, shape (e,)
        ``lambda_t``, eq. (4), metres.
    rotation_m : ndarray, shape (e,)
        ``lambda_r``, eq. (6), metres.
    ground_m2 : ndarray, shape (e,)
        Shared observable ground, eq. (9), square metres.
    slide_bearing_deg : ndarray, shape (e,)
        Least constrained slide (eq. (4)'s eigenvector) as a bearing from grid north,
        degrees in ``[0, 180)``.
    pose_fixed : ndarray, shape (e,), bool
        Criteria (7) and (10) hold with ``min_constraint_m`` and ``min_ground_m2``.
    rigid_groups : tuple of ndarray (int64)
        Components of the standpoints (indices ``0..k-1``) joined by pose-fixing links,
        largest first (ties: smallest index first); a standpoint without one is its own group.
    min_constraint_m, min_ground_m2 : float
        The thresholds ``pose_fixed`` was judged with (metres, square metres).
    """

    constraint_m: NDArray[np.float64]
    rotation_m: NDArray[np.float64]
    ground_m2: NDArray[np.float64]
    slide_bearing_deg: NDArray[np.float64]
    pose_fixed: NDArray[np.bool_]
    rigid_groups: tuple[NDArray[np.int64], ...]
    min_constraint_m: float
    min_ground_m2: float

    @property
    def n_sliding(self) -> int:
        """Links predicted to slide (``pose_fixed`` false)."""
        return int((~self.pose_fixed).sum())


def rigid_groups(
    n: int, edges: NDArray[np.int64], fixed: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], ...]:
    """Components of ``n`` nodes joined by the ``edges`` (shape (e, 2)) where ``fixed``,
    largest first, ties by smallest member (with every edge: the overlap graph's components)."""
    if n == 0:
        return ()
    e = np.asarray(edges, np.int64).reshape(-1, 2)[np.asarray(fixed, bool)]
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = connected_components(adj, directed=False)
    groups = (np.flatnonzero(labels == c) for c in np.unique(labels))
    return tuple(sorted(groups, key=lambda g: (-len(g), int(g[0]))))


def link_geometry(
    site: Site,
    params: PlanParameters,
    vis: Visibility,
    xy: NDArray[np.float64],
    edges: NDArray[np.int64],
) -> LinkGeometry:
    """Rate every link of a plan by the geometry of its shared walls (module docstring).

    Parameters
    ----------
    site : Site
        The site (its walls; its buildings and obstacles occlude the ground).
    params : PlanParameters
        ``max_range_m``, ``min_range_m``, ``min_constraint_m``, ``min_ground_m2`` are used.
    vis : Visibility
        The scanned wall intervals of the plan's standpoints (viewer ``i`` = ``xy[i]``).
    xy : ndarray, shape (k, 2)
        The standpoints, site CRS metres.
    edges : ndarray, shape (e, 2), int64
        The links, as pairs of rows of ``xy``.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    lo, hi = edges.min(axis=1), edges.max(axis=1)
    n_e = len(edges)
    lam_t, lam_r = np.zeros(n_e), np.zeros(n_e)
    bearing = np.zeros(n_e)
    if n_e:
        geo = pair_geometry(vis, site.walls, max_range_m=params.max_range_m)
        nv = max(vis.n_viewers, len(xy), 1)
        pos = {int(k): j for j, k in enumerate((geo.a * nv + geo.b).tolist())}
        # an edge whose standpoints share no wall has no pair (all zero: nothing is fixed)
        rows = np.array([pos.get(int(a) * nv + int(b), -1) for a, b in zip(lo, hi, strict=True)])
        has = rows >= 0
        lam_t[has] = geo.translation_m[rows[has]]
        lam_r[has] = geo.rotation_m[rows[has]]
        d = geo.weak_direction[rows[has]]
        bearing[has] = np.degrees(np.arctan2(d[:, 0], d[:, 1])) % 180.0
    ground = shared_ground_m2(
        site, xy, lo, hi, min_range_m=params.min_range_m, max_range_m=params.max_range_m
    )
    fixed = (
        (lam_t >= params.min_constraint_m - TOL)  # (7), translation
        & (lam_r >= params.min_constraint_m - TOL)  # (7), heading
        & (ground >= params.min_ground_m2 - TOL)  # (10)
    )
    bearing = np.where(bearing >= 180.0 - 1e-9, 0.0, bearing)
    return LinkGeometry(
        constraint_m=lam_t,
        rotation_m=lam_r,
        ground_m2=ground,
        slide_bearing_deg=bearing,
        pose_fixed=fixed,
        rigid_groups=rigid_groups(len(xy), edges, fixed),
        min_constraint_m=float(params.min_constraint_m),
        min_ground_m2=float(params.min_ground_m2),
    )


def _weakness(
    constraint_m: float, rotation_m: float, ground_m2: float, min_c: float, min_g: float
) -> str:
    why = []
    if constraint_m < min_c - TOL:
        why.append(f"walls facing one way ({constraint_m:.1f} m across)")
    if rotation_m < min_c - TOL:
        why.append(f"heading weakly held ({rotation_m:.1f} m)")
    if ground_m2 < min_g - TOL:
        why.append(f"{ground_m2:.0f} m² shared ground")
    return ", ".join(why)


class LinkArrays(Protocol):
    """The per-link arrays :func:`link_lines` reads: :class:`LinkGeometry` (computed) and
    :class:`planner.plan.model.PlanLinks` (read from a plan) both have them."""

    @property
    def constraint_m(self) -> NDArray[np.float64]: ...
    @property
    def rotation_m(self) -> NDArray[np.float64]: ...
    @property
    def ground_m2(self) -> NDArray[np.float64]: ...
    @property
    def slide_bearing_deg(self) -> NDArray[np.float64]: ...
    @property
    def pose_fixed(self) -> NDArray[np.bool_]: ...


def link_lines(
    ids: NDArray[np.int64],
    edges: NDArray[np.int64],
    links: LinkArrays,
    groups: tuple[NDArray[np.int64], ...],
    *,
    min_constraint_m: float,
    min_ground_m2: float,
    max_links: int = 8,
) -> list[str]:
    """The summary lines of ``planner plan`` / ``planner check`` about the links' geometry
    (standpoints named by ``ids``; ``links`` row ``j`` for ``edges[j]``; ``groups`` hold rows
    of ``ids``)."""
    constraint_m, rotation_m, ground_m2 = links.constraint_m, links.rotation_m, links.ground_m2
    slide_bearing_deg, pose_fixed = links.slide_bearing_deg, links.pose_fixed
    n_e = len(edges)
    if n_e == 0:
        return []
    weak = np.flatnonzero(~np.asarray(pose_fixed, bool))
    head = (
        f"link geometry (walls facing two ways: constraint ≥ {min_constraint_m:g} m; "
        f"shared ground ≥ {min_ground_m2:g} m²): "
    )
    if len(weak) == 0:
        return [head + f"all {n_e} links fix the pose"]
    lines = [
        head
        + f"{len(weak)} of {n_e} links predicted to slide; "
        + (
            "the other links still hold every standpoint rigidly"
            if len(groups) <= 1
            else f"{len(groups)} rigid groups"
        )
    ]
    for j in weak[:max_links]:
        a, b = (int(ids[v]) for v in edges[j])
        why = _weakness(
            constraint_m[j], rotation_m[j], ground_m2[j], min_constraint_m, min_ground_m2
        )
        lines.append(
            f"  {a}–{b}: {why}"
            + (
                f"; slides along bearing {round(float(slide_bearing_deg[j])) % 180}°"
                if constraint_m[j] < min_constraint_m - TOL
                else ""
            )
        )
    if len(weak) > max_links:
        lines.append(f"  ... {len(weak) - max_links} more (see --json)")
    if len(groups) > 1:
        shown = ", ".join("{" + ", ".join(str(int(ids[v])) for v in g) + "}" for g in groups[:6])
        more = f" and {len(groups) - 6} more" if len(groups) > 6 else ""
        lines.append(f"  rigid groups: {shown}{more}")
        lines.append(
            "  → plan with --registrability geometry, add a standpoint that sees walls facing "
            "two ways from both sides of a sliding link, or place registration targets there; "
            "check the scans with `planner register`"
        )
    return lines
