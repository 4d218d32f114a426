"""sync.json and sync.png: what sync found, in numbers and at a glance."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dbtools.aligned import FLAG_NAMES, SCHEMA_VERSION

from .pipeline import SYNC_VERSION, SyncResult
from .streams import SyncParams

__all__ = [
    "sync_summary",
    "write_sync_json",
    "plot_sync",
    "mapping_uncertainty",
    "session_refinement",
]


def _frame_times(result: SyncResult) -> np.ndarray:
    return np.asarray(result.frame_times_ns, np.float64)


def mapping_uncertainty(result: SyncResult, step_s: float = 1.0) -> dict | None:
    """The 1-sigma uncertainty of the mapped glove time per frame (ms): its model, its
    median / max over the session's frames, and sampled every ``step_s`` seconds."""
    if result.mapping_cov is None:
        return None
    t = _frame_times(result)
    u = result.uncertainty_ns(t) / 1e6
    o = result.origin_ns
    ts = np.arange(t[0], t[-1] + 1, step_s * 1e9)
    c = result.mapping_cov
    return {
        "model": "sqrt(var_offset + (t - ref)^2 var_drift + 2 (t - ref) cov), t - ref in ms",
        "var_offset_ms2": float(c[0, 0]) / 1e12,
        "var_drift_ppm2": float(c[1, 1]),
        "cov_offset_drift_ms_ppm": float(c[0, 1]) / 1e6,
        "drift_se_ppm": float(np.sqrt(c[1, 1])),
        "median_ms": float(np.median(u)),
        "max_ms": float(u.max()),
        "first_frame_ms": float(u[0]),
        "last_frame_ms": float(u[-1]),
        "sampled": {
            "time_s": [round((x - o) / 1e9, 3) for x in ts],
            "sigma_ms": [round(float(v), 4) for v in result.uncertainty_ns(ts) / 1e6],
        },
    }


def session_refinement(result: SyncResult) -> dict | None:
    """The whole-session timing events and the robust fit through them (None if not run)."""
    f = result.session_fit
    if f is None:
        return None
    o = result.origin_ns
    res = f.residuals_ns() / 1e6
    inl = np.array([e.inlier for e in f.events])
    return {
        "events": len(f.events),
        "inliers": f.n_inliers,
        "event_sigma_ms": f.sigma_ns / 1e6,
        "residual_rms_ms": float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else None,
        "prior_drift_ppm": None if f.prior is None else f.prior[0],
        "prior_se_ppm": None if f.prior is None else f.prior[1],
        "timing_events": [
            {
                "time_s": round((e.t_ns - o) / 1e9, 4),
                "offset_ms": e.offset_ns / 1e6,
                "residual_ms": float(r),
                "r": e.r,
                "openness_change": e.change,
                "inlier": e.inlier,
                "channel": e.channel,
            }
            for e, r in zip(f.events, res, strict=True)
        ],
    }


def _versions() -> dict:
    from dbtools.provenance import versions

    return {
        **versions("numpy", "scipy", "pandas"),
        "sync": SYNC_VERSION,
        "aligned_schema": SCHEMA_VERSION,
    }


def sync_summary(
    result: SyncResult, params: SyncParams, table=None, extra: dict | None = None
) -> dict:
    """The content of sync.json (times in seconds from the first frame unless named *_ns)."""
    o = result.origin_ns
    c = result.clock
    d = {
        "offset_ms": c.offset_ns / 1e6,
        "drift_ppm": c.drift_ppm,
        "ref_time_s": (c.ref_ns - o) / 1e9,
        "ref_time_ns": int(round(c.ref_ns)),
        "offset_at_first_frame_ms": c.offset_at(o) / 1e6,
        "model": "glove_time = frame_time - offset - drift_ppm*1e-6*(frame_time - ref_time_ns)",
        "drift_source": result.drift_source,
        "mapping_drift_ppm": result.mapping_drift,
        "mapping_drift_se_ppm": result.mapping_drift_se,
        "residual_ms": result.residual_ms,
        "residual_openness": result.residual_openness,
        "confidence": result.confidence,
        "low_confidence": result.low_confidence,
        "warnings": list(result.warnings),
        "frame_period_ms": result.frame_period_ns / 1e6,
        "origin_ns": o,
        "gestures": {
            k: {"camera": v["camera"].to_dict(o), "glove": v["glove"].to_dict(o)}
            for k, v in result.gestures.items()
        },
        "correlation": {
            k: {
                "offset_ms": p.offset_ns / 1e6,
                "r": p.r,
                "frames": p.n_frames,
                "second_peak_offset_ms": None
                if p.second_offset_ns is None
                else p.second_offset_ns / 1e6,
                "second_peak_r": p.second_r,
                "ambiguity": p.ambiguity,
            }
            for k, p in result.peaks.items()
        },
        "edge_offsets_ms": {
            n: {"time_s": (te - o) / 1e9, "offset_ms": off / 1e6, "model_ms": c.offset_at(te) / 1e6}
            for n, te, off in result.edge_offsets_ns
        },
        "mapping_uncertainty": mapping_uncertainty(result),
        "session_refinement": session_refinement(result),
        "override": result.override,
        "parameters": {**params.to_dict(), "max_gap_ms_used": result.max_gap_ns / 1e6},
        "versions": _versions(),
    }
    if table is not None:
        flags = table["flags"].to_numpy()
        d["frames"] = int(len(table))
        d["flag_counts"] = {
            name: int(np.count_nonzero(flags & bit)) for bit, name in FLAG_NAMES.items()
        }
    if extra:
        d.update(extra)
    return d


def write_sync_json(path: str | os.PathLike, summary: dict) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(summary, indent=1, default=float))
    os.replace(tmp, path)
    return path


def _plot_residual(ax, result: SyncResult) -> None:
    """Event offsets minus the fitted clock over the session, with the +-2 sigma mapping band."""
    o = result.origin_ns
    if result.frame_times_ns is not None and result.mapping_cov is not None:
        t = _frame_times(result)
        u = 2 * result.uncertainty_ns(t) / 1e6
        ax.fill_between(
            (t - o) / 1e9, -u, u, color="tab:green", alpha=0.2, label="+-2 sigma mapping"
        )
    f = result.session_fit
    if f is not None and f.events:
        te = (np.array([e.t_ns for e in f.events]) - o) / 1e9
        res = f.residuals_ns() / 1e6
        inl = np.array([e.inlier for e in f.events])
        ax.plot(te[inl], res[inl], "o", ms=4, color="tab:blue", label="transition (inlier)")
        if (~inl).any():
            ax.plot(te[~inl], res[~inl], "x", ms=6, color="tab:red", label="rejected outlier")
        lim = max(3.0, float(np.percentile(np.abs(res[inl]), 100)) * 1.3) if inl.any() else 3.0
        ax.set_ylim(-lim, lim)
        title = (
            f"residual over the session: {f.n_inliers} of {len(f.events)} transitions, "
            f"event scatter {f.sigma_ns / 1e6:.2f} ms"
        )
    else:
        title = "residual over the session: no whole-session refinement"
    for _name, te, off in result.edge_offsets_ns:
        ax.plot((te - o) / 1e9, (off - result.clock.offset_at(te)) / 1e6, "s", ms=4, color="k")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_title(title + " (squares: gesture edges)", fontsize=9)
    ax.set_xlabel("time from first frame (s)")
    ax.set_ylabel("offset - fitted clock (ms)")
    if ax.get_legend_handles_labels()[0]:  # no whole-session fit and no band: nothing to name
        ax.legend(fontsize=7, loc="upper right")


def plot_sync(
    path: str | os.PathLike, result: SyncResult, t_cam: np.ndarray, t_glove: np.ndarray
) -> Path:
    """Both openness signals before (glove stamps as recorded) and after alignment, per gesture,
    and the residual of the timing events against the fitted clock over the whole session."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(result.gestures) or ["start"]
    fig = plt.figure(figsize=(6.5 * len(keys), 8.6))
    grid = fig.add_gridspec(3, len(keys), height_ratios=(1, 1, 0.9))
    axes = np.array([[fig.add_subplot(grid[i, j]) for j in range(len(keys))] for i in range(2)])
    _plot_residual(fig.add_subplot(grid[2, :]), result)
    o = result.origin_ns
    tc = (np.asarray(t_cam, np.float64) - o) / 1e9
    tg_raw = (np.asarray(t_glove, np.float64) - o) / 1e9
    tg_al = (result.clock.camera_time(np.asarray(t_glove, np.float64)) - o) / 1e9
    for j, key in enumerate(keys):
        pair = result.gestures.get(key)
        if pair:
            c, g = pair["camera"], pair["glove"]
            lo, hi = (c.start - o) / 1e9 - 1.0, (c.end - o) / 1e9 + 1.0
        else:
            lo, hi = tc[0], min(tc[-1], tc[0] + 12)
        for i, (tg, title) in enumerate(
            (
                (tg_raw, "before: glove stamps as recorded"),
                (tg_al, "after: glove mapped to camera time"),
            )
        ):
            ax = axes[i, j]
            sg = (tg >= lo) & (tg <= hi)
            sc = (tc >= lo) & (tc <= hi)
            ax.plot(
                tg[sg],
                result.glove_open[sg],
                "-",
                color="tab:orange",
                lw=1.2,
                label="glove openness",
            )
            ax.plot(
                tc[sc], result.camera_open[sc], "o", ms=3, color="tab:blue", label="camera openness"
            )
            if pair:
                for t_ev, col in ((c.t_rise, "tab:blue"), (c.t_fall, "tab:blue")):
                    ax.axvline((t_ev - o) / 1e9, color=col, ls="--", lw=0.8)
                for span in (c.fist1, c.open, c.fist2):
                    ax.axvspan(
                        (span[0] - o) / 1e9, (span[1] - o) / 1e9, color="tab:blue", alpha=0.06
                    )
                g_ev = (g.t_rise, g.t_fall)
                for t_ev in g_ev:
                    x = (t_ev - o) / 1e9 if i == 0 else (result.clock.camera_time(t_ev) - o) / 1e9
                    ax.axvline(x, color="tab:orange", ls=":", lw=0.8)
            ax.set_xlim(lo, hi)
            ax.set_title(f"{key} gesture, {title}", fontsize=9)
            ax.set_xlabel("time from first frame (s)")
            ax.set_ylabel("openness (0 fist, 1 open)")
            if i == 0 and j == 0:
                ax.legend(fontsize=8, loc="upper right")
    conf = "n/a" if result.confidence is None else f"{result.confidence:.2f}"
    fig.suptitle(
        f"offset {result.clock.offset_ns / 1e6:.2f} ms, drift {result.clock.drift_ppm:.1f} ppm "
        f"\n({result.drift_source}), confidence {conf}"
        + ("  LOW CONFIDENCE" if result.low_confidence else ""),
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
