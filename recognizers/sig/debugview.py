"""Debug view of one SIG extraction: silhouette, inscribed circle, segments and the signature plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .signature import PERS, PHI_A, PHI_B, PHI_M, RHO_M, SigResult, W, Z

__all__ = ["draw_sig"]


def draw_sig(
    res: SigResult, depth_m: np.ndarray, out: str | Path, title: str = "", zoom: bool = True
) -> Path:
    """Write a PNG with (left) the depth image, silhouette outline, circle, centre and coloured
    segments, and (right) ρ(φ) along the boundary with the kept segments and their numbers.
    ``zoom``: the left panel shows only the silhouette's surroundings (whole frames hold a small
    hand), else the whole image.

    Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    b = res.boundary
    cx, cy, r = res.circle
    cmap = plt.get_cmap("tab10")
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1, 1.4]})
    d = np.where(depth_m > 0, depth_m, np.nan)
    ax0.imshow(d, cmap="gray_r")
    ax0.imshow(np.ma.masked_where(res.mask == 0, res.mask), cmap="autumn", alpha=0.25)
    ax0.add_patch(plt.Circle((cx, cy), r, fill=False, color="cyan", lw=1.5))
    ax0.plot([cx], [cy], "c+")
    kept_rank = {k: i for i, k in enumerate(res.kept)}
    for k, s in enumerate(res.segments):
        idx = _arc(s.start, s.end, len(b))
        p = b.points[idx]
        if k == res.arm:
            col, lw = "0.5", 3
        elif k in kept_rank:
            col, lw = cmap(kept_rank[k] % 10), 2.5
        else:
            col, lw = "k", 1
        ax0.plot(p[:, 0], p[:, 1], "-", color=col, lw=lw)
        if k in kept_rank:
            pk = b.points[s.peak]
            ax0.text(pk[0], pk[1], str(kept_rank[k]), color=col, fontsize=10, weight="bold")
    ang = res.wrist_phi * 2 * np.pi - np.pi
    ax0.plot([cx, cx + 1.6 * r * np.cos(ang)], [cy, cy + 1.6 * r * np.sin(ang)], "--", color="0.4")
    ax0.set_title(title or "silhouette, circle, segments (grey: arm)")
    if zoom:  # the hand fills the panel: the mask's box with one palm radius of margin
        ys, xs = np.nonzero(res.mask)
        if ys.size:
            ax0.set_xlim(xs.min() - r, xs.max() + r)
            ax0.set_ylim(ys.max() + r, ys.min() - r)
    ax0.axis("off")
    rel = (b.phi - res.wrist_phi) % 1.0
    s0 = int(np.argmin(np.abs((rel + 0.5) % 1.0 - 0.5)))  # boundary pixel nearest the wrist
    order = np.roll(np.arange(len(b)), -s0)
    ax1.plot(rel[order], b.rho[order], ".", color="0.6", ms=1.5, label="ρ(φ) boundary")
    ax1.axhline(1.0, color="cyan", lw=1)
    sig = res.signature
    for i, row in enumerate(sig):
        col = cmap(i % 10)
        ax1.axvspan(
            row[PHI_A], row[PHI_B] if row[PHI_B] >= row[PHI_A] else 1.0, color=col, alpha=0.2
        )
        ax1.plot([row[PHI_M]], [row[RHO_M]], "o", color=col)
        ax1.vlines(row[PHI_M], row[RHO_M] - row[PERS], row[RHO_M], color=col, lw=3)
        txt = f"{i}: π={row[PERS]:.2f} w={row[W]:.3f}"
        if row[Z]:
            txt += f" z={row[Z]:.3g}"
        ax1.text(row[PHI_M], row[RHO_M] + 0.05, txt, fontsize=7, color=col, rotation=60)
    for x in (0.2, 0.8):
        ax1.axvline(x, color="0.4", ls=":", lw=1)
    ax1.set_xlim(0, 1)
    ax1.set_xlabel("φ from the wrist (turns)")
    ax1.set_ylabel("ρ (radii)")
    ax1.set_title(f"signature: {len(sig)} segments (bars: persistence)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _arc(start: int, end: int, n: int) -> np.ndarray:
    if start <= end:
        return np.arange(start, end + 1)
    return np.concatenate([np.arange(start, n), np.arange(0, end + 1)])
