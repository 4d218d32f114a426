"""SRC (eqs. 7-10, optional per-class K-SVD) and the Table I baselines on feature vectors.

All take X (n, m) training vectors (rows) and integer labels y (n,), and
predict a class index per query vector.
"""

from __future__ import annotations

import numpy as np

from recognizers.src.ksvd import ksvd
from recognizers.src.sparse import SparseCoder, class_residuals

__all__ = ["SRCClassifier", "NearestNeighbour", "NearestSubspace", "LinearSVM"]


class SRCClassifier:
    """Sparse-representation classification.

    Parameters
    ----------
    lam : lasso weight of the l1 code (eq. 9, Lagrangian form).
    ksvd_atoms : atoms per class after K-SVD (None or 0: keep every training sample, eq. 7).
    ksvd_nonzero, ksvd_iter : K-SVD sparsity and iterations.
    solver : "lars" (lasso homotopy) or "omp" (greedy, ``max_nonzero`` atoms), see ``sparse``.
    max_nonzero : stop the code after this many atoms (None: the feature length).
    """

    def __init__(
        self,
        lam: float = 0.01,
        ksvd_atoms: int | None = 30,
        ksvd_nonzero: int = 4,
        ksvd_iter: int = 8,
        seed: int = 0,
        solver: str = "lars",
        max_nonzero: int | None = None,
    ) -> None:
        self.solver = solver
        self.max_nonzero = max_nonzero
        self.lam = float(lam)
        self.ksvd_atoms = ksvd_atoms
        self.ksvd_nonzero = int(ksvd_nonzero)
        self.ksvd_iter = int(ksvd_iter)
        self.seed = int(seed)

    def fit(self, X: np.ndarray, y: np.ndarray, map_fn=None) -> "SRCClassifier":
        """``map_fn(fn, items)`` (``Recognizer.map_frames``) may run the per-class K-SVD
        dictionaries on an executor's workers; by default they are learnt here."""
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        self.n_classes = int(y.max()) + 1
        cols, idx = [], []
        self.ksvd_errors: dict[int, list[float]] = {}
        per_class = {c: X[y == c].T for c in range(self.n_classes)}  # (m, n_i)
        jobs = [
            (c, (Xi, self.ksvd_atoms, self.ksvd_nonzero, self.ksvd_iter, self.seed + c))
            for c, Xi in per_class.items()
            if self.ksvd_atoms and Xi.shape[1] > self.ksvd_atoms
        ]
        run = map_fn or (lambda fn, items: [fn(None, it) for it in items])
        learnt = dict(zip([c for c, _ in jobs], run(_ksvd_job, [j for _, j in jobs]), strict=True))
        for c, Xi in per_class.items():
            if Xi.shape[1] == 0:
                continue
            if c in learnt:
                D, err = learnt[c]
                self.ksvd_errors[c] = err
            else:
                D = Xi / np.maximum(np.linalg.norm(Xi, axis=0), 1e-12)
            cols.append(D)
            idx.append(np.full(D.shape[1], c))
        self.H = np.hstack(cols)  # eq. (7)
        self.col_class = np.concatenate(idx)
        self.coder = SparseCoder(self.H, self.lam, self.max_nonzero, self.solver)
        return self

    def residuals(self, h: np.ndarray) -> np.ndarray:
        t = self.coder.code(h)  # eq. (9)
        return class_residuals(self.H, h, t, self.col_class, self.n_classes)  # eq. (10)

    def predict_one(self, h: np.ndarray) -> tuple[int, np.ndarray]:
        r = self.residuals(h)
        return int(np.argmin(r)), r


def _ksvd_job(_shared, job: tuple) -> tuple[np.ndarray, list[float]]:
    """One class's K-SVD dictionary and errors (runs in executor workers)."""
    Xi, atoms, nonzero, iters, seed = job
    D, _, err = ksvd(Xi, atoms, nonzero, iters, seed)
    return D, err


class NearestNeighbour:
    """1-NN, Euclidean distance (Table I, method 1)."""

    def fit(self, X, y):
        self.X = np.asarray(X, dtype=np.float64)
        self.y = np.asarray(y)
        self.n_classes = int(self.y.max()) + 1
        return self

    def predict_one(self, h):
        d = np.linalg.norm(self.X - h[None, :], axis=1)
        per = np.full(self.n_classes, np.inf)
        np.minimum.at(per, self.y, d)
        return int(self.y[int(np.argmin(d))]), per


class NearestSubspace:
    """Nearest subspace (Table I, method 2): each class is the span of its top ``rank`` singular vectors.

    (With n_i > m the span of all class samples would be the whole space, so the
    class subspace is truncated; ``rank`` is its dimension.)
    """

    def __init__(self, rank: int = 8) -> None:
        self.rank = int(rank)

    def fit(self, X, y):
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y)
        self.n_classes = int(y.max()) + 1
        self.bases = []
        for c in range(self.n_classes):
            Xi = X[y == c].T
            if Xi.shape[1] == 0:
                self.bases.append(np.zeros((X.shape[1], 0)))
                continue
            U, _, _ = np.linalg.svd(Xi, full_matrices=False)
            self.bases.append(U[:, : min(self.rank, U.shape[1])])
        return self

    def predict_one(self, h):
        r = np.array([np.linalg.norm(h - B @ (B.T @ h)) for B in self.bases])
        return int(np.argmin(r)), r


class LinearSVM:
    """Linear SVM, one-vs-rest (Table I, methods 3 and 4)."""

    def __init__(self, C: float = 10.0) -> None:
        self.C = float(C)

    def fit(self, X, y):
        from sklearn.svm import LinearSVC

        self.n_classes = int(np.max(y)) + 1
        self.svm = LinearSVC(C=self.C, max_iter=20000).fit(np.asarray(X), np.asarray(y))
        return self

    def predict_one(self, h):
        s = self.svm.decision_function(h[None, :])[0]
        full = np.full(self.n_classes, -np.inf)
        full[self.svm.classes_] = s
        return int(self.svm.classes_[int(np.argmax(s))]), -full
