"""Least-squares calibration fit from recorded calibration poses.

The user holds known poses (flat hand, fist, pinches, spread, wrist bent, ...)
while the glove records; each recorded reading ``u`` (normalised, see
``glove.calibration``) is paired with the pose's model angles.  The target
model angles are turned into target sensor angles with the exact inverse of
the direct map (``dbtools.glovemap``), and every sensor's offset, gain and
coupling terms (``COUPLINGS``) are fitted by linear least squares, with a small
ridge that pulls unidentifiable coupling terms to zero.  The residual is
reported per model joint (and per sensor) in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbtools.errors import DataError
from dbtools.glovemap import EXTRA_NAMES
from dbtools.handmodel import ANGLE_DOF

from .calibration import COUPLINGS, Calibration, sensor_names


@dataclass
class FitReport:
    """Residuals of a fit: RMS per model DoF (21 + 3 extras) and per sensor, radians; sample count."""

    joint_rms: dict[str, float]
    sensor_rms: dict[str, float]
    n_samples: int

    def worst(self, k: int = 3) -> list[tuple[str, float]]:
        items = [(n, v) for n, v in self.joint_rms.items() if np.isfinite(v)]
        return sorted(items, key=lambda t: -t[1])[:k]

    def to_dict(self) -> dict:
        return {
            "joint_rms_rad": self.joint_rms,
            "sensor_rms_rad": self.sensor_rms,
            "n_samples": self.n_samples,
        }


def fit_calibration(
    u: np.ndarray,
    angles21: np.ndarray,
    extras: np.ndarray | None = None,
    *,
    flexion_sign: int = 1,
    abduction_sign: int = 1,
    couplings: tuple[tuple[str, str], ...] = COUPLINGS,
    ridge: float = 1e-4,
) -> tuple[Calibration, FitReport]:
    """Fit a calibration.

    Parameters
    ----------
    u : (N, n) normalised readings (n = 18 or 22).
    angles21 : (N, 21) the model angles of the poses held, radians (NaN = unknown).
    extras : (N, 3) palm arch / wrist pitch / wrist yaw, radians (NaN = unknown; None = all unknown).
    flexion_sign, abduction_sign : the sign convention of the fitted sensor angles.
    couplings : which (sensor, source) coupling terms to fit.
    ridge : weight pulling coupling terms towards 0 (in units of u).

    Returns
    -------
    (Calibration, FitReport)
    """
    u = np.asarray(u, dtype=np.float64)
    a = np.asarray(angles21, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] not in (18, 22):
        raise ValueError(f"u must have shape (N, 18|22), got {u.shape}")
    if a.shape != (u.shape[0], 21):
        raise ValueError(f"angles21 must have shape ({u.shape[0]}, 21), got {a.shape}")
    n_samples, n = u.shape
    e = np.full((n_samples, 3), np.nan) if extras is None else np.asarray(extras, dtype=np.float64)
    names = sensor_names(n)
    proto = Calibration(
        np.ones(n), np.zeros(n), flexion_sign=flexion_sign, abduction_sign=abduction_sign
    )
    target = proto.sensor_angles_from_model(a, e)  # NaN propagates to the sensors it touches
    gain, offset, coup = np.zeros(n), np.zeros(n), np.zeros((n, n))
    for k, nm in enumerate(names):
        rows = np.isfinite(target[:, k])
        srcs = [names.index(s) for t, s in couplings if t == nm and s in names]
        if rows.sum() < 2 + len(srcs) or np.ptp(u[rows, k]) < 1e-3:
            raise DataError(
                f"calibration poses do not move sensor {nm!r} enough to fit it "
                f"({int(rows.sum())} usable samples, reading range {np.ptp(u[rows, k]) if rows.any() else 0:.4f})"
            )
        x = np.column_stack([np.ones(rows.sum()), u[rows, k]] + [u[rows, j] for j in srcs])
        y = target[rows, k]
        if srcs and ridge > 0:
            reg = np.zeros((len(srcs), x.shape[1]))
            reg[np.arange(len(srcs)), 2 + np.arange(len(srcs))] = np.sqrt(ridge * rows.sum())
            x, y = np.vstack([x, reg]), np.concatenate([y, np.zeros(len(srcs))])
        p, *_ = np.linalg.lstsq(x, y, rcond=None)
        offset[k], gain[k] = p[0], p[1]
        for j, c in zip(srcs, p[2:], strict=True):
            coup[k, j] = c
    cal = Calibration(
        gain, offset, coup, flexion_sign, abduction_sign, info={"fitted_from": int(n_samples)}
    )
    s_pred = cal.sensor_angles(u)
    a_pred, e_pred = cal.to_model(u)

    def rms(d: np.ndarray) -> float:
        d = d[np.isfinite(d)]
        return float(np.sqrt(np.mean(d**2))) if d.size else float("nan")

    joint = {nm: rms(a_pred[:, i] - a[:, i]) for i, nm in enumerate(ANGLE_DOF)}
    joint.update({nm: rms(e_pred[:, i] - e[:, i]) for i, nm in enumerate(EXTRA_NAMES)})
    sensor = {nm: rms(s_pred[:, k] - target[:, k]) for k, nm in enumerate(names)}
    report = FitReport(joint, sensor, n_samples)
    cal.info["fit_rms_rad_max"] = max(v for v in joint.values() if np.isfinite(v)) if joint else 0.0
    return cal, report
