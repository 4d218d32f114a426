"""The demo flow: a list of steps on the simulated rig, each printing one progress line."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from dbtools.errors import UserError


def _step(n: int, total: int, text: str) -> float:
    print(f"[{n}/{total}] {text}", flush=True)
    return time.perf_counter()


def render_sequence(out: Path, seconds: float, seed: int, fps: float = 30.0) -> dict:
    """Render a protocol motion at ``fps`` into out/sim_frames and a contact sheet."""
    from capture.sim_motion import session_motion
    from capture.sim_render import SimRenderer
    from dbtools.viz import contact_sheet, depth_to_bgr

    motion = session_motion(max(seconds, 8.0), seed=seed)
    renderer = SimRenderer(seed=seed)
    frames_dir = out / "sim_frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    n = int(seconds * fps)
    ts = (np.arange(n) * 1e9 / fps).astype(np.int64)
    sheet_at = set(np.linspace(0, n - 1, 12).astype(int).tolist())
    tiles, labels = [], []
    t0 = time.perf_counter()
    for i, t in enumerate(ts):
        pose, label, fdir = motion.at(int(t))
        f = renderer.render(pose, fdir)
        cv2.imwrite(str(frames_dir / f"depth_{i:05d}.png"), f.depth)
        cv2.imwrite(str(frames_dir / f"color_{i:05d}.jpg"), f.color)
        cv2.imwrite(str(frames_dir / f"parts_{i:05d}.png"), f.parts)
        if i in sheet_at:
            tiles += [f.color, depth_to_bgr(f.depth, 300, 2400)]
            labels += [f"{i / fps:5.2f}s {label}", "depth"]
    dt = time.perf_counter() - t0
    sheet = out / "contact_sheet.png"
    cv2.imwrite(str(sheet), contact_sheet(tiles, labels, cols=4))
    return {"frames": n, "seconds": dt, "sheet": sheet, "dir": frames_dir}


def run_demo(out: str | Path, seconds: float = 8.0, seed: int = 0) -> int:
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create output folder {out}: {e.strerror}") from None
    total = 1
    _step(1, total, f"rendering {seconds:.0f} s of simulated RGB-D at 30 fps (fist-open-fist, postures, wrist sweep)")
    r = render_sequence(out, seconds, seed)
    print(f"      {r['frames']} frames in {r['seconds']:.1f} s ({r['frames'] / r['seconds']:.0f} frames/s, "
          f"render + PNG/JPEG encode) -> {r['dir']}")
    print(f"      contact sheet: {r['sheet']}")
    print(f"demo finished: {out.resolve()}")
    return 0
