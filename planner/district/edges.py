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
5 000-viewer tile), so it is called per pair of *cells* (squares of ``max_range_m`` holding the
viewers) that hold at least one (E1) pair, on the viewers of those two cells only: its memory
follows the cell pair. A pair's shared pieces lie on the walls both viewers scan, so its sums
are the same in the cell-pair call as in a call on all viewers. (E3) is evaluated only for the
pairs passing (E1) and (E2).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.coverage.overlap import pairwise_overlap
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


def constrained_pairs(
    vis: Visibility,
    site: Site,
    xy: NDArray[np.float64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
    params: PlanParameters,
) -> NDArray[np.bool_]:
    """(E2) for the viewer pairs ``(a[p], b[p])``, ``a < b``: one
    :func:`~planner.coverage.registrability.pair_geometry` call per pair of ``max_range_m``
    cells holding such pairs, on those cells' viewers only (see the module docstring)."""
    out = np.zeros(len(a), bool)
    if len(a) == 0:
        return out
    n = vis.n_viewers
    _, cell = np.unique(np.floor(xy / params.max_range_m).astype(np.int64), axis=0,
                        return_inverse=True)  # fmt: skip
    cell = cell.ravel().astype(np.int64)
    n_cells = int(cell.max()) + 1
    ca, cb = cell[a], cell[b]
    key = np.minimum(ca, cb) * n_cells + np.maximum(ca, cb)
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    for group in np.split(order, bounds):
        x, y = divmod(int(key[group[0]]), n_cells)
        members = np.flatnonzero((cell == x) | (cell == y))  # sorted: a < b survives the map
        geo = pair_geometry(vis.subset(members), site.walls, max_range_m=params.max_range_m)
        if len(geo.a) == 0:
            continue
        have = members[geo.a] * n + members[geo.b]
        srt = np.argsort(have)
        have, fine = have[srt], geo.constrained(params.min_constraint_m)[srt]
        want = a[group] * n + b[group]
        at = np.minimum(np.searchsorted(have, want), len(have) - 1)
        out[group] = (have[at] == want) & fine[at]
    return out
