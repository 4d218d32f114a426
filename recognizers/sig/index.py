"""A packed database of signatures with the indexing speed-ups of SIG section 6.

Speed-ups (each switchable):
- clustering by the number of segments whose persistence exceeds ``cluster_pers``
  (a query is matched only against entries whose count is within ``cluster_tol``);
- a threshold ``centroid_max`` on the distance between signature centroids
  (w-weighted mean peak angle, turns from the wrist): entries farther away are
  not compared with the EMD.
If the speed-ups leave fewer than ``k`` candidates, the search falls back to
the whole database, so that a query always gets ``k`` answers.

Independently of those (``prune``, on by default, also for the exhaustive
search): the candidates are visited by increasing lower bound of the
dissimilarity (``emd.lower_bounds``), and the transport problem is solved only
while the bound does not exceed the k-th best distance found so far. This never
changes the answer, only how many pairs are solved.

The defaults (0.3 radii, exact count, 0.03 turns) were chosen on a validation
split inside the ASL training part (train 2/3 of it, validate on the last 1/3),
never on the test queries: there they compare about 11% of the entries and
classify slightly better than the exhaustive search (0.79-0.80 vs 0.76).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .emd import EmdParams, nearest
from .signature import PERS, PHI_M, W

__all__ = ["IndexParams", "SignatureIndex"]


@dataclass(frozen=True)
class IndexParams:
    speedups: bool = True
    cluster: bool = True
    cluster_pers: float = 0.3  #: radii
    cluster_tol: int = 0  #: segments
    centroid: bool = True
    centroid_max: float = 0.03  #: turns
    prune: bool = True  #: skip candidates by the exact lower bound (same answers)

    def to_dict(self) -> dict:
        return asdict(self)


def _centroid(sig: np.ndarray) -> float:
    w = sig[:, W].sum()
    return float((sig[:, W] * sig[:, PHI_M]).sum() / w) if w > 0 else 0.5


class SignatureIndex:
    """Signatures of N database entries, stacked: entry e is ``data[offsets[e]:offsets[e+1]]``."""

    def __init__(self, sigs: list[np.ndarray], params: IndexParams = IndexParams()) -> None:
        self.params = params
        sizes = np.array([len(s) for s in sigs], np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.data = (
            np.ascontiguousarray(np.concatenate(sigs, 0), np.float64) if sigs else np.zeros((0, 7))
        )
        self.centroids = np.array([_centroid(s) for s in sigs], np.float64)
        self.keys = np.array([self.key(s) for s in sigs], np.int64)
        self._all = np.arange(len(sigs), dtype=np.int64)

    def __len__(self) -> int:
        return int(self.offsets.size - 1)

    def key(self, sig: np.ndarray) -> int:
        return int(np.count_nonzero(sig[:, PERS] > self.params.cluster_pers))

    def nbytes(self) -> int:
        """Memory held by the packed signatures and their index arrays."""
        return int(
            self.data.nbytes
            + self.offsets.nbytes
            + self.centroids.nbytes
            + self.keys.nbytes
            + self._all.nbytes
        )

    def candidates(self, q: np.ndarray, k: int = 1) -> np.ndarray:
        """Entry indices to compare with query ``q`` under the active speed-ups."""
        p = self.params
        if not p.speedups or len(self) == 0:
            return self._all
        keep = np.ones(len(self), bool)
        if p.cluster:
            keep &= np.abs(self.keys - self.key(q)) <= p.cluster_tol
        if p.centroid and len(q):
            keep &= np.abs(self.centroids - _centroid(q)) <= p.centroid_max
        cand = self._all[keep]
        if cand.size < k:
            return self._all
        return cand

    def query(
        self, q: np.ndarray, k: int = 5, emd: EmdParams | None = None
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """The k nearest entries of query signature ``q``.

        Returns
        -------
        (indices (k,), distances (k,), number of EMDs computed), ordered by distance and then
        entry index.
        """
        emd = emd or EmdParams()
        cand = self.candidates(q, k)
        return nearest(q, self.data, self.offsets, cand, k, emd, self.params.prune)
