"""How ``sync_streams`` combines the hull-area channel's fit with the hull-deficit one
(``sync.pipeline._second_channel``), with each channel's fit given (mutation tests).

The gesture search and the refinement of the second channel are replaced by the fit they
would return, so what is checked is the combination alone: a line and its covariance moved to
the first channel's reference, the inverse-variance weights, and the covariance bound.
"""

from __future__ import annotations

import numpy as np
import pytest

import sync.pipeline as pl
from sync.clockfit import ClockModel
from sync.refine import SessionFit, TimingEvent
from sync.streams import SyncParams


class _Sig:
    hull = np.ones(4)


class _Coarse:
    peaks = {"start": object()}


def _combine(monkeypatch, fit1: SessionFit, fit2: SessionFit):
    monkeypatch.setattr(pl, "_camera_scale", lambda sig, gestures, whole, s: np.ones(4))
    monkeypatch.setattr(pl, "_fit_gestures", lambda *a, **k: _Coarse())
    monkeypatch.setattr(pl, "_refine", lambda *a, **k: (fit2.clock, "x", fit2, fit2.cov))
    t = np.arange(4) * 1e9
    return pl._second_channel(
        t, t, np.ones(4), _Sig(), {}, None, SyncParams(), 25e6, fit1, "gestures"
    )


def _moved(clock: ClockModel, cov: np.ndarray, ref_ns: float):
    """The same line and covariance expressed at another reference time: offset o + d x,
    x = (ref - ref0) in ns * 1e-6 (drift ppm times x is ns), cov J C J^T with J = [[1, x], [0, 1]]."""
    x = (ref_ns - clock.ref_ns) * 1e-6
    j = np.array([[1.0, x], [0.0, 1.0]])
    return ClockModel(clock.offset_at(ref_ns), clock.drift_ppm, ref_ns), j @ cov @ j.T


def _fit(clock, cov):
    return SessionFit(clock, np.asarray(cov, float), [TimingEvent(0.0, 0.0, 1.0, 1.0)], 1e5)


def test_two_identical_channels_give_that_clock_and_covariance(monkeypatch):
    """Two channels that found the same line with the same uncertainty, the second expressed
    at a reference 40 s earlier: the combination is that line and that covariance (weights
    1/2, no disagreement), at every time of the session."""
    c1 = ClockModel(12e6, -35.0, 50e9)
    cov1 = np.array([[4e10, 3e5], [3e5, 9.0]])  # 0.2 ms offset, 3 ppm drift, correlated
    inv = np.array([[1.0, -40e3], [0.0, 1.0]])  # from 50 s back to 10 s: x = -40e3
    cov2 = inv @ cov1 @ inv.T
    c2 = ClockModel(c1.offset_at(10e9), -35.0, 10e9)
    assert np.allclose(_moved(c2, cov2, 50e9)[1], cov1)  # the same uncertainty, moved
    clock, src, fit, cov = _combine(monkeypatch, _fit(c1, cov1), _fit(c2, cov2))
    assert clock.ref_ns == 50e9
    assert clock.offset_ns == pytest.approx(12e6, abs=1e-3)
    assert clock.drift_ppm == pytest.approx(-35.0, abs=1e-9)
    assert np.allclose(cov, cov1, rtol=1e-9, atol=1e-6)
    t = np.linspace(0, 100e9, 11)
    assert np.allclose(fit.uncertainty_ns(t), _fit(c1, cov1).uncertainty_ns(t), rtol=1e-9)
    assert "weight 0.50" in src
    assert [e.channel for e in fit.events] == ["hull_deficit", "hull_area"]


def test_channels_weighted_by_their_offset_variance(monkeypatch):
    """The second channel, moved to the first's reference, has three times its offset
    variance: weights 3/4 and 1/4 on offset and drift; the covariance is the same weighted mean
    plus a (1 - a) diff diff^T of the two lines' disagreement."""
    c1 = ClockModel(10e6, 20.0, 30e9)
    cov1 = np.array([[1e10, 0.0], [0.0, 4.0]])
    c2_at_ref = ClockModel(10.4e6, 24.0, 30e9)
    cov2_at_ref = np.array([[3e10, 2e4], [2e4, 16.0]])
    back = np.array([[1.0, -20e3], [0.0, 1.0]])  # expressed at 10 s: x = -20e3 from 30 s
    c2 = ClockModel(c2_at_ref.offset_at(10e9), 24.0, 10e9)
    cov2 = back @ cov2_at_ref @ back.T
    clock, src, fit, cov = _combine(monkeypatch, _fit(c1, cov1), _fit(c2, cov2))
    a = 0.75
    assert clock.offset_ns == pytest.approx(a * 10e6 + (1 - a) * 10.4e6, abs=1e-3)
    assert clock.drift_ppm == pytest.approx(a * 20.0 + (1 - a) * 24.0, abs=1e-9)
    diff = np.array([-0.4e6, -4.0])
    want = a * cov1 + (1 - a) * cov2_at_ref + a * (1 - a) * np.outer(diff, diff)
    assert np.allclose(cov, want, rtol=1e-9)
    assert "weight 0.25" in src
