"""Sparse code of a test vector over the training dictionary (Xu et al. eq. 9) and eq. (10).

Eq. (9), ``min ||t||_1  s.t.  ||H t - h||_2 <= eps``, is solved in its
Lagrangian (basis-pursuit denoising / lasso) form,
``min_t 1/2 ||h - H t||^2 + lam ||t||_1``, by the homotopy / LARS-lasso path
on the precomputed Gram matrix ``H^T H`` (``recognizers.src.lasso``: scikit-learn's
``lars_path_gram`` path, compiled), which
is what the SRC literature recommends (Wright et al.'s "stable" version; see
docs/recognizers.md).  Each ``lam`` corresponds to
one ``eps`` of eq. (9).  The path also stops after ``max_nonzero`` atoms.

Eq. (10): the label is the class whose coefficients alone reconstruct h best,
``argmin_i ||h - H delta_i(t)||_2``.
"""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.linear_model import orthogonal_mp_gram

from recognizers.src.lasso import lasso_path_end

__all__ = ["SparseCoder", "class_residuals"]


class SparseCoder:
    """LARS-lasso coder over a fixed dictionary (columns unit-norm recommended).

    Parameters
    ----------
    H : (m, n) dictionary, one atom per column.
    lam : lasso weight in ``1/2 ||h - H t||^2 + lam ||t||_1``.
    max_nonzero : stop the path after this many active atoms (None: m).
    solver : "lars" (the lasso path, eq. 9) or "omp" (orthogonal matching pursuit with
        ``max_nonzero`` atoms, default 10: greedy l0, a fast contrast to the l1 code).
    """

    def __init__(
        self,
        H: np.ndarray,
        lam: float = 0.01,
        max_nonzero: int | None = None,
        solver: str = "lars",
    ) -> None:
        if solver not in ("lars", "omp"):
            raise ValueError(f"solver must be lars or omp, got {solver!r}")
        self.solver = solver
        self.H = np.ascontiguousarray(H, dtype=np.float64)
        if self.H.ndim != 2:
            raise ValueError(f"dictionary must be (m, n), got shape {self.H.shape}")
        self.m, self.n = self.H.shape
        self.lam = float(lam)
        self.max_nonzero = int(max_nonzero) if max_nonzero else (self.m if solver == "lars" else 10)
        self.gram = self.H.T @ self.H

    def code(self, h: np.ndarray) -> np.ndarray:
        """The sparse coefficient vector t (n,) of one test vector h (m,)."""
        h = np.asarray(h, dtype=np.float64).ravel()
        if h.shape[0] != self.m:
            raise ValueError(f"test vector has {h.shape[0]} values, dictionary rows {self.m}")
        Xy = self.H.T @ h
        if self.solver == "omp":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return np.asarray(
                    orthogonal_mp_gram(
                        self.gram, Xy, n_nonzero_coefs=min(self.max_nonzero, self.n, self.m)
                    ),
                    dtype=np.float64,
                ).ravel()
        return lasso_path_end(Xy, self.gram, self.m, self.lam / self.m, self.max_nonzero)


def class_residuals(
    H: np.ndarray, h: np.ndarray, t: np.ndarray, class_index: np.ndarray, n_classes: int
) -> np.ndarray:
    """``||h - H delta_i(t)||_2`` for every class i (eq. 10); (n_classes,) float64.

    ``class_index`` (n,) gives the class (0..n_classes-1) of every column of H.
    """
    h = np.asarray(h, dtype=np.float64).ravel()
    out = np.empty(n_classes)
    nz = np.nonzero(t)[0]
    base = float(h @ h)
    out[:] = np.sqrt(base)
    if len(nz) == 0:
        return out
    ci = class_index[nz]
    for c in np.unique(ci):
        sel = nz[ci == c]
        r = h - H[:, sel] @ t[sel]
        out[c] = np.sqrt(float(r @ r))
    return out
