"""The frozen input of the standpoint-network optimisation (a set cover with overlap).

:class:`CoverProblem` is what :mod:`planner.coverage.pieces` derives from a site and what
:mod:`planner.network.milp` solves. It can also be written by hand (tests, teaching notebooks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.errors import ParameterError

#: Tolerance on ``overlap_m >= min_overlap_m`` of an overlap-graph edge, metres.
EDGE_TOLERANCE_M = 1e-9


@dataclass(frozen=True, slots=True, eq=False)
class CoverProblem:
    """Set cover with registrability (overlap) between candidate standpoints.

    Attributes
    ----------
    xy : ndarray, shape (n, 2)
        Candidate coordinates (site CRS, metres). Only reachable candidates appear here.
    candidate : ndarray, shape (n,), int64
        Row of each candidate in the :class:`planner.coverage.pieces.Coverage` it came from (grid
        candidates first, then points the user added off the grid, e.g. pins).
    scan : scipy.sparse.csr_matrix, shape (n, g), bool
        ``scan[p, k]``: candidate ``p`` scans merged wall piece ``k`` (every wall, targets or not;
        pieces with identical candidate sets are merged, their lengths add).
    piece_length_m : ndarray, shape (g,)
        Total length of each merged piece, metres.
    piece_target_length_m : ndarray, shape (g,)
        Part of that length on target walls (inside the boundary), metres.
    targets : ndarray, shape (r,), int64
        Pieces that must be covered: target length > 0 and scanned by at least one candidate.
    overlap_m : scipy.sparse.csr_matrix, shape (n, n), float64
        Shared scanned length between candidates (all walls), metres; symmetric; the diagonal is
        each candidate's total scanned length. Only pairs that share a piece are stored.
    min_overlap_m : float
        Candidates ``u, v`` are registrable neighbours when ``overlap_m[u, v] >= min_overlap_m``.
    pinned : ndarray, shape (k,), int64
        Rows that must be chosen (standpoints the user insists on).
    """

    xy: NDArray[np.float64]
    candidate: NDArray[np.int64]
    scan: sp.csr_matrix
    piece_length_m: NDArray[np.float64]
    piece_target_length_m: NDArray[np.float64]
    targets: NDArray[np.int64]
    overlap_m: sp.csr_matrix
    min_overlap_m: float
    pinned: NDArray[np.int64]

    def __post_init__(self) -> None:
        n, g = self.scan.shape
        if self.xy.shape != (n, 2) or self.candidate.shape != (n,):
            raise ParameterError("CoverProblem: xy/candidate do not match scan's rows.")
        if self.piece_length_m.shape != (g,) or self.piece_target_length_m.shape != (g,):
            raise ParameterError("CoverProblem: piece lengths do not match scan's columns.")
        if self.overlap_m.shape != (n, n):
            raise ParameterError("CoverProblem: overlap_m must be n x n.")
        if len(self.targets) and (self.targets.min() < 0 or self.targets.max() >= g):
            raise ParameterError("CoverProblem: targets index outside the pieces.")

    @property
    def n_candidates(self) -> int:
        return int(self.scan.shape[0])

    def edges(self) -> NDArray[np.int64]:
        """Overlap-graph edges ``(u, v)``, ``u < v``, with ``overlap_m >= min_overlap_m``."""
        m = sp.triu(self.overlap_m, k=1).tocoo()
        keep = m.data >= self.min_overlap_m - EDGE_TOLERANCE_M
        return np.stack([m.row[keep], m.col[keep]], axis=1).astype(np.int64)


def scanned_columns(
    matrix: sp.csr_matrix, rows: NDArray[np.bool_] | None = None
) -> NDArray[np.bool_]:
    """Columns holding a nonzero entry in the (selected) rows of a CSR matrix, shape (g,), bool.

    ``np.asarray(matrix[rows].sum(axis=0)).ravel() > 0`` without its copies: the row subset
    and scipy's int64 copy of a boolean matrix's data (256 MiB each for the 51 M entries of the
    Helsinki 300 m coverage).

    Parameters
    ----------
    matrix : scipy.sparse.csr_matrix, shape (n, g)
        Any dtype; explicitly stored zeros count as absent.
    rows : ndarray, shape (n,), bool, optional
        Only these rows (default: all).
    """
    m = sp.csr_matrix(matrix)
    n = m.shape[0]
    sel = np.ones(n, bool) if rows is None else np.asarray(rows, bool)
    if sel.shape != (n,):
        raise ParameterError(f"scanned_columns: rows must have shape ({n},), got {sel.shape}.")
    nonzero = m.data if m.data.dtype == np.bool_ else m.data != 0  # no copy for bool
    return _columns_hit(m.indptr, m.indices, nonzero, sel, int(m.shape[1]))


@numba.njit(cache=True)
def _columns_hit(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    nonzero: NDArray[np.bool_],
    rows: NDArray[np.bool_],
    n_cols: int,
) -> NDArray[np.bool_]:
    out = np.zeros(n_cols, np.bool_)
    for i in range(len(indptr) - 1):
        if rows[i]:
            for k in range(indptr[i], indptr[i + 1]):
                if nonzero[k]:
                    out[indices[k]] = True
    return out


def problem_from_matrix(
    scan: NDArray[np.bool_] | sp.spmatrix,
    piece_length_m: NDArray[np.float64],
    *,
    xy: NDArray[np.float64] | None = None,
    target: NDArray[np.bool_] | None = None,
    min_overlap_m: float = 0.0,
    pinned: NDArray[np.int64] | None = None,
) -> CoverProblem:
    """Build a :class:`CoverProblem` from a plain candidates x pieces incidence matrix.

    Overlap is derived as ``scan @ diag(length) @ scan.T``. Handy for tests and notebooks.
    """
    s = sp.csr_matrix(cast(Any, scan), dtype=bool)  # dense or sparse in: scipy-stubs can't say
    n, g = s.shape
    length = np.asarray(piece_length_m, dtype=float)
    tgt = np.ones(g, bool) if target is None else np.asarray(target, bool)
    sf = s.astype(float)
    overlap = (sf @ sp.diags(length) @ sf.T).tocsr()
    scanned = np.asarray(s.sum(axis=0)).ravel() > 0
    return CoverProblem(
        xy=np.zeros((n, 2)) if xy is None else np.asarray(xy, float),
        candidate=np.arange(n, dtype=np.int64),
        scan=s,
        piece_length_m=length,
        piece_target_length_m=np.where(tgt, length, 0.0),
        targets=np.flatnonzero(tgt & scanned & (length > 0)).astype(np.int64),
        overlap_m=overlap,
        min_overlap_m=float(min_overlap_m),
        pinned=np.zeros(0, np.int64) if pinned is None else np.asarray(pinned, np.int64),
    )
