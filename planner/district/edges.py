"""The overlap edges of district network problems (tiles, seam repair, seam windows, re-check).

A network problem reads overlaps only through its edges: pairs ``{u, v}`` with

* (E1) ``L_uv >= min_overlap_m`` (shared scanned wall, all walls; the paper's rule), and, under
  ``registrability: geometry``,
* (E2) the shared walls fix the planar pose: ``lambda_t >= min_constraint_m`` and
  ``lambda_r >= min_constraint_m`` (criterion (7) of :mod:`planner.coverage.registrability`),
* (E3) they share ``A_uv >= min_ground_m2`` of observable ground (criterion (10) there).

:func:`edge_overlap` returns the overlap matrix restricted to those pairs (diagonal kept), so
``CoverProblem.edges()`` and every adjacency built with ``overlap >= min_overlap_m`` give exactly
the edge set the untiled planner uses (:func:`planner.pipeline._with_registrability` keeps the
pairs passing (E2)-(E3) of every length; the ones below (E1) are no edges there either).

Memory: (E1) is summed row by row (:func:`planner.coverage.overlap.pairwise_overlap` with a
threshold), so only viewer pairs in contact are ever held, never their interval pairs. (E2)
needs the shared pieces of each pair; :func:`planner.coverage.registrability.pair_geometry`
lists every intersecting interval pair of the viewers it is given (several GiB for a
5 000-viewer tile), so it is called per pair of *cells* (squares of ``max_range_m``, quartered
while a call would exceed :data:`MAX_INTERVAL_PAIRS`) that hold (E1) pairs, on the viewers of
those pairs only: its memory follows the call, not the tile. A pair's sums depend only on the
two viewers' intervals, so they are the same in any call that holds both viewers. (E3) is
evaluated only for the pairs passing (E1) and (E2).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.coverage.overlap import count_interval_pairs, pairwise_overlap
from planner.coverage.registrability import pair_geometry, shared_ground_m2
from planner.coverage.visibility import Visibility
from planner.params import PlanParameters
from planner.site.model import Site


def edge_overlap(
    vis: Visibility, site: Site, xy: NDArray[np.float64], params: PlanParameters
) -> sp.csr_matrix:
    """Overlap matrix of the viewers of ``vis`` holding only their overlap edges (E1)-(E3).

    Parameters
    ----------
    vis : Visibility
        Scanned intervals of the viewers on ``site``'s walls (all walls, targets or not).
    site : Site
        The (sub-)site: its walls for (E2), its buildings and obstacles for (E3).
    xy : ndarray, shape (n, 2)
        The viewers' positions (site CRS, metres).
    params : PlanParameters
        ``min_overlap_m``, ``registrability``, ``min_constraint_m``, ``min_ground_m2``,
        ``min_range_m``, ``max_range_m``.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
        Symmetric; diagonal = each viewer's scanned length; off-diagonal = shared length,
        metres, stored only for the edges.
    """
    ov = pairwise_overlap(vis, min_overlap_m=params.min_overlap_m)
    if params.registrability == "length" or vis.n_viewers < 2:
        return ov
    up = sp.triu(ov, k=1).tocoo()
    a, b = up.row.astype(np.int64), up.col.astype(np.int64)
    ok = constrained_pairs(vis, site, np.asarray(xy, float), a, b, params)  # (E2)
    if ok.any():  # (E3) on the pairs passing (E1) and (E2) only
        area = shared_ground_m2(
            site, xy, a[ok], b[ok], min_range_m=params.min_range_m,
            max_range_m=params.max_range_m, at_least_m2=params.min_ground_m2,
        )  # fmt: skip
        ok[np.flatnonzero(ok)[area < params.min_ground_m2 - 1e-9]] = False
    n = ov.shape[0]
    a, b, val = a[ok], b[ok], up.data[ok]
    diag = ov.diagonal()
    rows = np.concatenate([a, b, np.arange(n)])
    cols = np.concatenate([b, a, np.arange(n)])
    return sp.csr_matrix((np.concatenate([val, val, diag]), (rows, cols)), shape=(n, n))


#: Largest number of intersecting interval pairs given to one ``pair_geometry`` call (it holds
#: about 200 bytes per pair: 1 M pairs ~ 0.2 GiB); denser cell pairs are split into quarters.
MAX_INTERVAL_PAIRS = 1_000_000


def constrained_pairs(
    vis: Visibility,
    site: Site,
    xy: NDArray[np.float64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
    params: PlanParameters,
) -> NDArray[np.bool_]:
    """(E2) for the viewer pairs ``(a[p], b[p])``, ``a < b``: one
    :func:`~planner.coverage.registrability.pair_geometry` call per pair of cells (side
    ``max_range_m``, halved while a call would list more than :data:`MAX_INTERVAL_PAIRS`
    interval pairs) on the viewers of that cell pair's pairs only (see the module docstring)."""
    out = np.zeros(len(a), bool)
    if len(a):
        _cell_pairs(vis, site, np.asarray(xy, float), a, b, params, np.arange(len(a)),
                    params.max_range_m, out)  # fmt: skip
    return out


def _cell_pairs(
    vis: Visibility, site: Site, xy: NDArray[np.float64], a: NDArray[np.int64],
    b: NDArray[np.int64], params: PlanParameters, idx: NDArray[np.int64], size: float,
    out: NDArray[np.bool_],
) -> None:  # fmt: skip
    """Group the pairs ``idx`` by their pair of ``size`` cells and solve each group."""
    ij = np.floor(xy / size).astype(np.int64)
    _, cell = np.unique(ij, axis=0, return_inverse=True)
    cell = cell.ravel().astype(np.int64)
    n_cells = int(cell.max()) + 1
    ca, cb = cell[a[idx]], cell[b[idx]]
    key = np.minimum(ca, cb) * n_cells + np.maximum(ca, cb)
    order = np.argsort(key, kind="stable")
    for group in np.split(idx[order], np.flatnonzero(np.diff(key[order])) + 1):
        members = np.unique(np.concatenate([a[group], b[group]]))  # sorted: a < b survives
        sub = vis.subset(members)
        if size > 2 * params.grid_step_m and count_interval_pairs(sub) > MAX_INTERVAL_PAIRS:
            _cell_pairs(vis, site, xy, a, b, params, group, size / 2, out)
            continue
        geo = pair_geometry(sub, site.walls, max_range_m=params.max_range_m)
        if len(geo.a) == 0:
            continue
        n = vis.n_viewers
        have = members[geo.a] * n + members[geo.b]
        srt = np.argsort(have)
        have, fine = have[srt], geo.constrained(params.min_constraint_m)[srt]
        want = a[group] * n + b[group]
        at = np.minimum(np.searchsorted(have, want), len(have) - 1)
        out[group] = (have[at] == want) & fine[at]
