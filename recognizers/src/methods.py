"""The Xu et al. methods of ``handdb bench``: SRC with joint / BoF-only / Fourier-only features
(the paper's Fig. 8) and the Table I baselines with the same features.

========== =========================== ===========================
name       classifier                  feature (m = 60)
========== =========================== ===========================
src        SRC (K-SVD dictionary)      joint, q/m = 0.6 (p=24, q=36)
src-bof    SRC (K-SVD dictionary)      BoF-SIFT only (q = 60)
src-fourier SRC (K-SVD dictionary)     contour Fourier only (p = 60)
nn-joint   nearest neighbour           joint
ns-joint   nearest subspace            joint
svm-bof    linear SVM                  BoF-SIFT only
svm-joint  linear SVM                  joint
========== =========================== ===========================

Every option of ``XuRecognizer`` can be passed through ``make_method(name, **options)``.
"""

from __future__ import annotations

import inspect
import json
from collections import Counter

import numpy as np

from recognizers.base import FrameError, Prediction, Recognizer, register_method, release_frames
from recognizers.src.bof import Codebook, SiftParams
from recognizers.src.classifiers import LinearSVM, NearestNeighbour, NearestSubspace, SRCClassifier
from recognizers.src.features import FeatureExtractor, RawFeatures, joint_vector, split_length

__all__ = ["XuRecognizer"]

_CACHE: dict[tuple, RawFeatures] = {}
_CACHE_MAX = 30000


def _cache_key(sample, fx: FeatureExtractor) -> tuple | None:
    fp = getattr(sample, "frame_path", None)
    if fp is None:
        return None
    try:
        d, c = fp("depth"), fp("color") if fx.use_color else None
    except (KeyError, TypeError):
        return None
    if d is None:
        return None
    # a perturbed copy (recognizers.perturb) shares the file paths but not the pixels
    return (
        str(d),
        str(c),
        json.dumps(fx.params(), sort_keys=True),
        fx.use_color,
        getattr(sample, "perturbation", None),
    )


def raw_features_cached(sample, fx: FeatureExtractor) -> RawFeatures:
    """Raw features of a database sample, memoised per frame file and extractor settings."""
    key = _cache_key(sample, fx)
    if key is not None and key in _CACHE:
        return _CACHE[key]
    raw = fx.raw_sample(sample)
    if key is not None:
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.clear()
        _CACHE[key] = raw
    return raw


class XuRecognizer(Recognizer):
    """Xu et al. (2012) posture classifier.

    Every parameter is a method option (``handdb bench --method src:key=value``) and is
    recorded by ``params()``.  Defaults are the paper's where it states one (m = 60,
    q/m = 0.6, the whole depth pipeline, SRC with K-SVD dictionaries); the others are
    documented choices (docs/recognizers.md).

    Parameters
    ----------
    classifier : "src", "nn", "ns" or "svm".
    m : joint feature length p + q.
    bof_ratio : q / m (1 = BoF-SIFT only, 0 = Fourier only).
    segment : "auto" (whole pipeline; crops detected and given the nearest silhouette),
        "whole-frame" or "nearest", see ``features``.
    track, track_gap : Kalman tracking over consecutive frames of a sequence.
    median : median window of the depth preprocessing (0 = none).
    detect_candidates : chamfer candidates ranked by eq. 2 (whole frames).
    detector : whole-frame detection without a track: "chamfer", "handloc" or
        "handloc+chamfer" (``dbtools.handseg.HandExtractor``).
    lam : SRC lasso weight (eq. 9 in Lagrangian form, on unit-norm vectors).
    solver : SRC coder, "lars" (lasso homotopy, the l1 problem) or "omp" (greedy l0, contrast).
    max_nonzero : SRC coder stops after this many atoms (0 = m).
    ksvd_atoms : SRC atoms per class after K-SVD (0 = the raw training samples).
    ksvd_nonzero, ksvd_iter : K-SVD sparsity T0 and iterations.
    block_weight : weight of the BoF block against the (unit) Fourier block in the joint
        vector, after each block is scaled to unit norm (1 = equal).
    sift_mode, sift_size, sift_step, sift_scale, mask_color, root_sift : ``bof.SiftParams``.
    bof_norm : BoF histogram normalisation, "l1", "l2" or "power".
    ns_rank : nearest-subspace dimension.
    svm_c : linear SVM C.
    min_keypoints : fewer SIFT descriptors is a frame error.
    seed : codebook / K-SVD seed.
    tau_m : depth band of the nearest silhouette, metres.
    """

    tasks = ("classify",)

    @property
    def requires(self) -> tuple[str, ...]:
        return ("depth", "color") if self.q > 0 else ("depth",)

    def __init__(
        self,
        name: str = "src",
        classifier: str = "src",
        m: int = 60,
        bof_ratio: float = 0.6,
        segment: str = "auto",
        track: bool = True,
        track_gap: int = 1,
        median: int = 4,
        detect_candidates: int = 40,
        detector: str = "handloc+chamfer",
        lam: float = 0.01,
        solver: str = "lars",
        max_nonzero: int = 0,
        ksvd_atoms: int = 30,
        ksvd_nonzero: int = 4,
        ksvd_iter: int = 8,
        block_weight: float = 1.0,
        sift_mode: str = "dense",
        sift_size: int = 128,
        sift_step: int = 6,
        sift_scale: float = 16.0,
        mask_color: bool = True,
        root_sift: bool = True,
        bof_norm: str = "power",
        ns_rank: int = 8,
        svm_c: float = 10.0,
        min_keypoints: int = 3,
        seed: int = 0,
        tau_m: float = 0.25,
    ) -> None:
        if classifier not in ("src", "nn", "ns", "svm"):
            raise ValueError(f"classifier must be src, nn, ns or svm, got {classifier!r}")
        if solver not in ("lars", "omp"):
            raise ValueError(f"solver must be lars or omp, got {solver!r}")
        if bof_norm not in ("l1", "l2", "power"):
            raise ValueError(f"bof_norm must be l1, l2 or power, got {bof_norm!r}")
        if not 0 <= float(bof_ratio) <= 1:
            raise ValueError(f"bof_ratio must be between 0 and 1, got {bof_ratio}")
        if int(m) < 1:
            raise ValueError(f"m must be >= 1, got {m}")
        if float(block_weight) <= 0:
            raise ValueError(f"block_weight must be > 0, got {block_weight}")
        self.name = name
        self.classifier = classifier
        self.m = int(m)
        self.bof_ratio = float(bof_ratio)
        self.p, self.q = split_length(self.m, self.bof_ratio)
        self.lam, self.ksvd_atoms, self.ns_rank, self.svm_c = (
            float(lam),
            int(ksvd_atoms),
            int(ns_rank),
            float(svm_c),
        )
        self.solver = solver
        self.max_nonzero = int(max_nonzero)
        self.ksvd_nonzero, self.ksvd_iter = int(ksvd_nonzero), int(ksvd_iter)
        self.block_weight = float(block_weight)
        self.bof_norm = bof_norm
        self.seed = int(seed)
        self.fx = FeatureExtractor(
            p_max=max(self.p, 60),
            use_color=self.q > 0,
            segment=segment,
            min_keypoints=min_keypoints,
            tau_m=tau_m,
            track=track,
            track_gap=track_gap,
            median=median,
            detect_candidates=detect_candidates,
            detector=detector,
            sift=SiftParams(
                mode=sift_mode,
                size=int(sift_size),
                step=int(sift_step),
                scale=float(sift_scale),
                mask_color=bool(mask_color),
                root=bool(root_sift),
            ),
        )
        self.skipped: Counter = Counter()
        self.seg_counts: Counter = Counter()

    def params(self) -> dict:
        return {
            "classifier": self.classifier,
            "m": self.m,
            "p": self.p,
            "q": self.q,
            "bof_ratio": self.bof_ratio,
            "block_weight": self.block_weight,
            "bof_norm": self.bof_norm,
            "lam": self.lam,
            "solver": self.solver,
            "max_nonzero": self.max_nonzero,
            "ksvd_atoms": self.ksvd_atoms,
            "ksvd_nonzero": self.ksvd_nonzero,
            "ksvd_iter": self.ksvd_iter,
            "ns_rank": self.ns_rank,
            "svm_c": self.svm_c,
            "seed": self.seed,
            "features": self.fx.params(),
            "train_skipped": dict(self.skipped),
            "n_train": getattr(self, "n_train", 0),
        }

    def info(self) -> dict:
        """How the frames were segmented (whole-frame detected / tracked, crops), fit and queries
        (also frames whose features came from the shared cache or from a worker)."""
        return {"segmentation": dict(self.seg_counts)}

    def _make_classifier(self):
        if self.classifier == "src":
            return SRCClassifier(
                self.lam,
                self.ksvd_atoms or None,
                self.ksvd_nonzero,
                self.ksvd_iter,
                seed=self.seed,
                solver=self.solver,
                max_nonzero=self.max_nonzero or None,
            )
        if self.classifier == "nn":
            return NearestNeighbour()
        if self.classifier == "ns":
            return NearestSubspace(self.ns_rank)
        return LinearSVM(self.svm_c)

    def vector(self, raw: RawFeatures) -> np.ndarray:
        """The joint feature v of one sample's raw features (after ``fit``)."""
        return joint_vector(raw, self.p, self.codebook, self.block_weight)

    def fit_raw(self, raws: list[RawFeatures], labels: list[str]) -> "XuRecognizer":
        """Fit on precomputed raw features (used by ``fit`` and by the Fig. 9 sweep)."""
        if not raws:
            raise ValueError("no usable training sample")
        self.classes = sorted(set(labels))
        cls = {c: i for i, c in enumerate(self.classes)}
        self.codebook = None
        if self.q > 0:
            self.codebook = Codebook(self.q, seed=self.seed, norm=self.bof_norm).fit(
                [r.sift for r in raws]
            )
        X = np.stack([self.vector(r) for r in raws])
        y = np.array([cls[c] for c in labels])
        clf = self._make_classifier()
        if isinstance(clf, SRCClassifier):  # per-class K-SVD on the executor's workers, if any
            self.model = clf.fit(X, y, self.map_frames)
        else:
            self.model = clf.fit(X, y)
        self.n_train = len(raws)
        return self

    def fit(self, db) -> "XuRecognizer":
        raws, labels = [], []
        self.skipped = Counter()
        samples = [s for s in db if s.label is not None]
        self.skipped["no label"] = len(db) - len(samples)
        samples = _recording_order(samples)
        for s, (raw, err) in zip(samples, self.map_frames(_raw_or_error, samples), strict=True):
            if err is not None:
                self.skipped[err.split(" (")[0]] += 1
                continue
            key = _cache_key(s, self.fx)
            if (
                key is not None
            ):  # computed in a worker: keep it here too (the other Xu methods reuse it)
                _CACHE.setdefault(key, raw)
            raws.append(raw)
            labels.append(str(s.label))
            self.seg_counts.update(raw.segmentation)
        self.skipped = Counter({k: v for k, v in self.skipped.items() if v})
        return self.fit_raw(raws, labels)

    def predict_raw(self, raw: RawFeatures) -> Prediction:
        k, scores = self.model.predict_one(self.vector(raw))
        return Prediction(label=self.classes[k], distances=[float(scores[k])])

    def predict_one(self, sample) -> Prediction:
        if not hasattr(self, "model"):
            raise RuntimeError(f"{self.name}: predict before fit")
        raw = raw_features_cached(sample, self.fx)
        self.seg_counts.update(raw.segmentation)
        return self.predict_raw(raw)


def _recording_order(samples: list) -> list:
    """Samples sorted by (sequence, frame) where both are known, so tracking sees a sequence
    in order; samples without them keep their place at the end."""
    known = [
        s
        for s in samples
        if getattr(s, "sequence", None) is not None and getattr(s, "frame", None) is not None
    ]
    if not known:
        return samples
    ids = {id(s) for s in known}
    rest = [s for s in samples if id(s) not in ids]
    return sorted(known, key=lambda s: (str(s.sequence), int(s.frame))) + rest


def _raw_or_error(rec: XuRecognizer, sample) -> tuple[RawFeatures | None, str | None]:
    """(raw features, None) or (None, reason) for one training sample; runs in executor workers."""
    try:
        return raw_features_cached(sample, rec.fx), None
    except FrameError as e:
        return None, str(e)
    finally:
        release_frames(sample)


def _factory(name: str, classifier: str, bof_ratio: float):
    def make(**options) -> XuRecognizer:
        kw = {"classifier": classifier, "bof_ratio": bof_ratio}
        kw.update(options)
        return XuRecognizer(name=name, **kw)

    make.options = tuple(_OPTIONS)
    return make


_OPTIONS = [
    k for k in inspect.signature(XuRecognizer.__init__).parameters if k not in ("self", "name")
]


for _name, _clf, _ratio in (
    ("src", "src", 0.6),
    ("src-bof", "src", 1.0),
    ("src-fourier", "src", 0.0),
    ("nn-joint", "nn", 0.6),
    ("ns-joint", "ns", 0.6),
    ("svm-bof", "svm", 1.0),
    ("svm-joint", "svm", 0.6),
):
    register_method(_name, _factory(_name, _clf, _ratio))
