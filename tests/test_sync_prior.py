"""The clock-mapping drift prior: the line through the best of several low quantiles of
``recv - stamp`` (``sync.prior.mapping_prior``), not the lower envelope alone.

``recv - stamp`` is the clock offset plus the drift times the time plus the receive latency
minus the stamps' own jitter.  With exact stamps the bins' minima lie on the drift line up to
the latency's floor; with jittered stamps a bin's minimum is a tail statistic of the jitter,
while every quantile still moves with the drift's slope.
"""

from __future__ import annotations

import numpy as np

from dbtools.handmodel import N_ANGLES
from sync.prior import PRIOR_BINS, PRIOR_QUANTILES, mapping_drift_ppm, mapping_prior
from sync.streams import GloveStream, SyncParams


def _streams(seed: int, jitter_ms: float, drift_ppm: float):
    """22 s of 90 Hz glove samples (1 % dropped), stamps with Gaussian jitter, receive times
    with a 3 ms floor and a 2 ms exponential tail (what ``sync.simulate`` draws)."""
    rng = np.random.default_rng(seed)
    s = np.arange(0, 22e9, 1e9 / 90)
    s = s[rng.random(len(s)) > 0.01]
    stamp = s - 0.1e9 - drift_ppm * 1e-6 * s + rng.normal(0, jitter_ms * 1e6, len(s))
    recv = s + 3e6 + rng.exponential(2e6, len(s))
    return stamp, recv


def _errors(jitter_ms: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower-envelope error, prior error, prior standard error), ppm, over 12 sessions."""
    old, new, se = [], [], []
    for seed in range(12):
        drift = 150 * np.sin(seed)
        stamp, recv = _streams(seed, jitter_ms, drift)
        old.append(mapping_drift_ppm(stamp, recv)[0] - drift)
        p = mapping_prior(
            GloveStream(
                stamp.astype(np.int64),
                np.zeros((len(stamp), N_ANGLES)),
                recv_ns=recv.astype(np.int64),
            )
        )
        new.append(p.drift_ppm - drift)
        se.append(p.se_ppm)
    return np.array(old), np.array(new), np.array(se)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def test_prior_with_jittered_stamps_beats_the_lower_envelope():
    """1 ms of stamp jitter: the lower envelope is off by 16.7 ppm RMS, the prior by 5.8
    (a 22 s session's end then moves 0.37 ms against 0.13 ms); bound: under half."""
    old, new, _se = _errors(1.0)
    assert _rms(new) < 0.5 * _rms(old)
    old, new, _se = _errors(0.3)
    assert _rms(new) < 0.85 * _rms(old)  # measured 4.0 vs 5.8 ppm


def test_prior_with_exact_stamps_keeps_the_envelope_precision():
    """No stamp jitter: the minimum is the best envelope, and the choice keeps it (measured
    0.68 vs 0.77 ppm RMS)."""
    old, new, _se = _errors(0.0)
    assert _rms(new) <= 1.1 * _rms(old) and _rms(new) < 1.5


def test_prior_standard_error_is_honest():
    """The chosen line's standard error comes from its own bins' scatter: the errors over
    36 sessions (0, 0.3, 1 ms jitter) are within 1 sigma about as often as a Gaussian's
    (median |z| measured 0.72-0.80; an honest one is 0.67) and never beyond 3.5."""
    z = np.concatenate([new / se for _old, new, se in (_errors(j) for j in (0.0, 0.3, 1.0))])
    assert 0.45 < np.median(np.abs(z)) < 1.0
    assert np.abs(z).max() < 3.5


def test_sync_params_choose_the_prior_rule():
    """``SyncParams.prior_bins`` / ``prior_quantiles`` default to the quantile choice;
    ``(0.0,)`` over 20 bins is the lower envelope alone (SYNC_VERSION 3)."""
    p = SyncParams()
    assert p.prior_bins == PRIOR_BINS == 40 and p.prior_quantiles == PRIOR_QUANTILES
    stamp, recv = _streams(3, 1.0, 80.0)
    glove = GloveStream(
        stamp.astype(np.int64), np.zeros((len(stamp), N_ANGLES)), recv_ns=recv.astype(np.int64)
    )
    old = mapping_prior(glove, 20, (0.0,))
    assert old.drift_ppm == mapping_drift_ppm(glove.t_ns, glove.recv_ns)[0]
    assert mapping_prior(glove).drift_ppm != old.drift_ppm
