"""The glove driver's clock mapping as a drift prior for sync.

The glove's stamps and the host's receive times share the host clock's rate
up to the glove's drift; the receive latency varies but its minimum does not,
so the lower envelope of ``recv - stamp`` over the session has the drift as
its slope (the passive min-offset estimator of Olson 2010).  Sync uses it as a
Gaussian prior (value, standard error) on the drift it fits from the openness
signals.

The minimum is the best envelope when the stamps are exact and the latency has a hard floor;
when the glove's stamps carry their own (symmetric) jitter, a bin's minimum is a tail statistic
of that jitter and scatters widely.  Every quantile of ``recv - stamp`` moves with the same slope
as long as the latency's distribution does not change over the session, so ``mapping_prior``
fits the line through several low quantiles of the bins (the minimum among them) and keeps the
one whose standard error, judged from its own bins' scatter, is smallest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # streams imports this module (the prior's defaults are sync parameters)
    from .streams import GloveStream

__all__ = ["DriftPrior", "PRIOR_BINS", "PRIOR_QUANTILES", "mapping_drift_ppm", "mapping_prior"]

# what a driver-reported residual drift is trusted to (it comes without an error estimate)
DRIVER_PRIOR_SE_PPM = 50.0
#: the bins and quantiles of ``recv - stamp`` ``mapping_prior`` fits lines through (0: minimum)
PRIOR_BINS = 40
PRIOR_QUANTILES = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)


@dataclass(frozen=True)
class DriftPrior:
    """A drift (ppm) known before the openness fit, its standard error (ppm) and where it came from."""

    drift_ppm: float
    se_ppm: float
    source: str


def mapping_drift_ppm(
    stamp_ns: np.ndarray,
    recv_ns: np.ndarray,
    n_bins: int = 20,
    quantiles: tuple[float, ...] = (0.0,),
) -> tuple[float, float]:
    """Drift (ppm) of glove stamps against host receive times, from a low envelope.

    For each of ``quantiles`` (0: the minimum, the lower envelope) that quantile of
    ``recv - stamp`` per time bin, fitted by a line (with rejection passes at 3 robust
    sigmas), has the drift as slope; the line with the smallest standard error is returned.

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
    bins = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (g >= a) & (g <= b)
        if sel.sum() >= 3:
            bins.append(sel)
    if len(bins) < 4:
        raise ValueError("too few glove samples to fit a clock mapping")
    best = None
    for q in quantiles:
        if q > 0:
            x = np.array([np.median(g[sel]) for sel in bins])
            y = np.array([np.quantile(d[sel], q) for sel in bins])
        else:  # the bin's minimum, at its own stamp
            k = [int(np.argmin(d[sel])) for sel in bins]
            x = np.array([g[sel][i] for sel, i in zip(bins, k, strict=True)])
            y = np.array([d[sel][i] for sel, i in zip(bins, k, strict=True)])
        fit = _envelope_line(x - g[0], y)
        if best is None or fit[1] < best[1]:
            best = fit
    return best


def _envelope_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(slope ppm, its standard error ppm) of the line through the bins' (x, y), ns."""
    keep = np.ones(len(x), bool)
    for _ in range(2):
        c = np.polyfit(x[keep], y[keep], 1)
        res = y - np.polyval(c, x)
        mad = np.median(np.abs(res[keep] - np.median(res[keep]))) * 1.4826 + 1e3
        keep = np.abs(res) < 3 * mad
    xk = x[keep]
    if keep.sum() >= 3:  # the line of the bins the last pass kept
        c = np.polyfit(xk, y[keep], 1)
    res = y[keep] - np.polyval(c, xk)
    # the slope's variance of a least-squares line: s^2 / sum (x - mean x)^2 (the normal matrix
    # of the uncentred ns-scale design has condition ~1e22: pinv would drop a singular value)
    var = (res @ res) / max(keep.sum() - 2, 1) / max(float(np.sum((xk - xk.mean()) ** 2)), 1e-300)
    return float(c[0] * 1e6), float(np.sqrt(var) * 1e6)


def mapping_prior(
    glove: GloveStream,
    n_bins: int = PRIOR_BINS,
    quantiles: tuple[float, ...] = PRIOR_QUANTILES,
) -> DriftPrior | None:
    """The drift prior of a glove stream: from its receive times (``mapping_drift_ppm`` with
    ``n_bins`` and ``quantiles``), else from its driver, else None."""
    if glove.recv_ns is not None and len(glove.t_ns) > 100:
        try:
            d, se = mapping_drift_ppm(glove.t_ns, glove.recv_ns, n_bins, tuple(quantiles))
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
