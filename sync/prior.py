"""The glove driver's clock mapping as a drift prior for sync.

The glove's stamps and the host's receive times share the host clock's rate
up to the glove's drift; the receive latency varies but its minimum does not,
so the lower envelope of ``recv - stamp`` over the session has the drift as
its slope (the passive min-offset estimator of Olson 2010).  Sync uses it as a
Gaussian prior (value, standard error) on the drift it fits from the openness
signals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .streams import GloveStream

__all__ = ["DriftPrior", "mapping_drift_ppm", "mapping_prior"]

# what a driver-reported residual drift is trusted to (it comes without an error estimate)
DRIVER_PRIOR_SE_PPM = 50.0


@dataclass(frozen=True)
class DriftPrior:
    """A drift (ppm) known before the openness fit, its standard error (ppm) and where it came from."""

    drift_ppm: float
    se_ppm: float
    source: str


def mapping_drift_ppm(
    stamp_ns: np.ndarray, recv_ns: np.ndarray, n_bins: int = 20
) -> tuple[float, float]:
    """Drift (ppm) of glove stamps against host receive times, from the lower envelope.

    The minimum of ``recv - stamp`` per time bin, fitted by a line (with
    rejection passes at 3 robust sigmas), has the drift as slope.

    Returns
    -------
    (drift_ppm, its standard error in ppm)

    Raises
    ------
    ValueError
        Fewer than 4 bins hold 3 samples or more.
    """
    g = np.asarray(stamp_ns, np.float64)
    d = np.asarray(recv_ns, np.float64) - g
    edges = np.linspace(g[0], g[-1], n_bins + 1)
    xs, ys = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (g >= a) & (g <= b)
        if sel.sum() >= 3:
            k = np.argmin(d[sel])
            xs.append(g[sel][k])
            ys.append(d[sel][k])
    x, y = np.array(xs), np.array(ys)
    if len(x) < 4:
        raise ValueError("too few glove samples to fit a clock mapping")
    keep = np.ones(len(x), bool)
    for _ in range(2):
        c = np.polyfit(x[keep] - x[0], y[keep], 1)
        res = y - np.polyval(c, x - x[0])
        mad = np.median(np.abs(res[keep] - np.median(res[keep]))) * 1.4826 + 1e3
        keep = np.abs(res) < 3 * mad
    xk = x[keep] - x[0]
    if keep.sum() >= 3:  # the line of the minima the last pass kept
        c = np.polyfit(xk, y[keep], 1)
    res = y[keep] - np.polyval(c, xk)
    # the slope's variance of a least-squares line: s^2 / sum (x - mean x)^2 (the normal matrix
    # of the uncentred ns-scale design has condition ~1e22: pinv would drop a singular value)
    var = (res @ res) / max(keep.sum() - 2, 1) / max(float(np.sum((xk - xk.mean()) ** 2)), 1e-300)
    return float(c[0] * 1e6), float(np.sqrt(var) * 1e6)


def mapping_prior(glove: GloveStream) -> DriftPrior | None:
    """The drift prior of a glove stream: from its receive times, else from its driver, else None."""
    if glove.recv_ns is not None and len(glove.t_ns) > 100:
        try:
            d, se = mapping_drift_ppm(glove.t_ns, glove.recv_ns)
        except ValueError:
            pass
        else:
            return DriftPrior(
                d, se, f"clock mapping (glove stamps vs host receive times, +-{se:.0f} ppm)"
            )
    if glove.mapping_drift_ppm is not None:
        return DriftPrior(
            float(glove.mapping_drift_ppm), DRIVER_PRIOR_SE_PPM, "glove driver clock mapping"
        )
    return None
