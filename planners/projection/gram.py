"""Sparse Gram matrices ``diag(w) + J^T diag(q) J`` whose pattern is computed once per J."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class Gram:
    """The matrices ``diag(w) + J^T diag(q) J`` for one J (n_rows, n), or for its rows ``rows``
    alone (the others left out), and many (w, q).

    Rows of J have at most 4 entries, so J^T diag(q) J is the sum of at most 16 products per
    row; their positions in the CSC pattern (the upper triangle with the diagonal, or with
    ``upper=False`` the whole symmetric matrix) are found once (``np.unique``) and the values
    are summed into it (``np.bincount``), with no sparse products: an eighth of the cost of
    scipy's ``J.T @ diag(q) @ J`` on the ALM's QPs. The Newton ALM builds it on the rows that are active or
    near it, not on all rows, whose pattern (and QDLDL's fill) is several times denser.
    Rows that join later (``widen``)
    are merged into the pattern instead of recomputing it.
    """

    def __init__(self, J: sp.csr_matrix, rows: np.ndarray | None = None, upper: bool = True):
        self.J, self.upper, self.n = J, upper, J.shape[1]
        if rows is None:
            rows, sub = np.arange(J.shape[0]), J
        else:
            sub = J[rows]
        self.t_row, codes, self.t_val = self._products(sub, rows)
        lin = np.concatenate([codes, np.arange(self.n) * (self.n + 1)])  # column-major: CSC order
        self.codes, self.t_pos = np.unique(lin, return_inverse=True)
        self._finish()

    def _products(self, J: sp.csr_matrix, rows: np.ndarray):
        """(row of the full J, CSC code ``col * n + row``, value) of every product a_c a_c' of
        two entries of a row of ``J`` (= the full J's ``rows``, sorted), in the order of the
        rows, then of the entry pairs."""
        n = self.n
        lens = np.diff(J.indptr)
        row = np.repeat(np.arange(J.shape[0]), lens)
        pos = np.arange(J.nnz) - J.indptr[row]  # slot of each entry within its row
        m = int(lens.max(initial=0))
        cols = np.full((J.shape[0], m), -1)
        vals = np.zeros((J.shape[0], m))
        cols[row, pos], vals[row, pos] = J.indices, J.data
        a, b = np.nonzero(np.ones((m, m), bool))
        ok = (cols[:, a] >= 0) & (cols[:, b] >= 0)
        if self.upper:
            ok &= cols[:, a] <= cols[:, b]  # row <= column
        t_row = np.nonzero(ok)[0]
        return rows[t_row], cols[:, b][ok] * n + cols[:, a][ok], (vals[:, a] * vals[:, b])[ok]

    def _finish(self) -> None:
        n = self.n
        self.indices = (self.codes % n).astype(np.int32)
        self.indptr = np.searchsorted(self.codes // n, np.arange(n + 1)).astype(np.int32)
        self.nnz = len(self.codes)
        self._matrix = None

    def widen(self, new: np.ndarray) -> None:
        """Add the rows ``new`` (sorted, none of them in yet) in place: the same pattern,
        products and summation order as a Gram built on all of its rows at once, at a
        fraction of the cost (no sort of the old products)."""
        if not len(new):
            return
        t_row, codes, t_val = self._products(self.J[new], new)
        cand = np.unique(codes)
        at = np.searchsorted(self.codes, cand)
        miss = self.codes[np.minimum(at, self.nnz - 1)] != cand
        missing = cand[miss]
        moved = np.arange(self.nnz) + np.searchsorted(missing, self.codes)  # old entries' new slots
        self.codes = np.insert(self.codes, at[miss], missing)
        T = len(self.t_row)
        # the products stay in the order of their rows: the new rows' go in between the old ones'
        ins = np.searchsorted(self.t_row, t_row)
        self.t_pos = np.concatenate([np.insert(moved[self.t_pos[:T]], ins, np.searchsorted(self.codes, codes)),
                                     moved[self.t_pos[T:]]])
        self.t_row = np.insert(self.t_row, ins, t_row)
        self.t_val = np.insert(self.t_val, ins, t_val)
        self._finish()

    def matrix(self, w: np.ndarray, q: np.ndarray) -> sp.csc_matrix:
        """diag(w) + J^T diag(q) J over the Gram's rows (CSC; w (n,), q (n_rows of J,): the
        other rows' entries are not read). One matrix object, refilled on every call: scipy's
        constructor cost more than the sums."""
        weights = np.concatenate([self.t_val * q[self.t_row], w])
        data = np.bincount(self.t_pos, weights=weights, minlength=self.nnz)
        if self._matrix is None:
            self._matrix = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
        else:
            self._matrix.data[:] = data
        return self._matrix
