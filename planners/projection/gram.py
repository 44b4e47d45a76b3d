"""Sparse Gram matrices ``diag(w) + J^T diag(q) J`` whose pattern is computed once per J."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class Gram:
    """The matrices ``diag(w) + J^T diag(q) J`` for one J (n_rows, n) and many (w, q).

    Rows of J have at most 4 entries, so J^T diag(q) J is the sum of at most 16 products per
    row; their positions in the CSC pattern (the upper triangle with the diagonal, or with
    ``upper=False`` the whole symmetric matrix) are found once (``np.unique``) and the values
    are summed into it (``np.bincount``), with no sparse products: an eighth of the cost of
    scipy's ``J.T @ diag(q) @ J`` on the ALM's QPs. The Newton ALM builds it on the rows that are active or
    near it, not on all rows: with all rows the pattern (and QDLDL's fill) was several times
    denser, 21 ms a factorisation at N = 64 against 3.5 ms.
    """

    def __init__(self, J: sp.csr_matrix, upper: bool = True):
        n = J.shape[1]
        lens = np.diff(J.indptr)
        row = np.repeat(np.arange(J.shape[0]), lens)
        pos = np.arange(J.nnz) - J.indptr[row]  # slot of each entry within its row
        m = int(lens.max(initial=0))
        cols = np.full((J.shape[0], m), -1)
        vals = np.zeros((J.shape[0], m))
        cols[row, pos], vals[row, pos] = J.indices, J.data
        a, b = np.nonzero(np.ones((m, m), bool))
        ok = (cols[:, a] >= 0) & (cols[:, b] >= 0)
        if upper:
            ok &= cols[:, a] <= cols[:, b]  # row <= column
        self.t_row = np.nonzero(ok)[0]
        ca, cb = cols[:, a][ok], cols[:, b][ok]
        self.t_val = (vals[:, a] * vals[:, b])[ok]
        lin = np.concatenate([cb * n + ca, np.arange(n) * (n + 1)])  # column-major: CSC order
        uniq, self.t_pos = np.unique(lin, return_inverse=True)
        self.indices = (uniq % n).astype(np.int32)
        self.indptr = np.searchsorted(uniq // n, np.arange(n + 1)).astype(np.int32)
        self.n, self.nnz = n, len(uniq)
        self._matrix = None

    def matrix(self, w: np.ndarray, q: np.ndarray) -> sp.csc_matrix:
        """diag(w) + J^T diag(q) J (CSC; w (n,), q (n_rows,)). One matrix object, refilled on
        every call: scipy's constructor cost more than the sums."""
        weights = np.concatenate([self.t_val * q[self.t_row], w])
        data = np.bincount(self.t_pos, weights=weights, minlength=self.nnz)
        if self._matrix is None:
            self._matrix = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
        else:
            self._matrix.data[:] = data
        return self._matrix
