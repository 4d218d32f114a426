"""``handdb annotate SESSION``: fit the glove-posed hand model to every depth frame."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dbtools.errors import DataError, UserError
from dbtools.handmodel import POINT_NAMES


def register(sub) -> None:
    p = sub.add_parser(
        "annotate",
        help="fit the hand model to each depth frame -> annotations.parquet",
        description="Per frame: segment the hand, back-project it, fit the wrist pose "
        "(6 DoF) of the hand model posed with the aligned glove angles (open3d "
        "point-to-plane ICP), optionally refine a few finger angles; write 3-D joints, "
        "2-D keypoints, rendered masks and fit quality into SESSION/annotations.parquet.",
    )
    p.add_argument(
        "session", metavar="SESSION", help="session folder with aligned.parquet (handdb sync)"
    )
    p.add_argument(
        "--preview",
        type=int,
        default=0,
        metavar="N",
        help="write overlays of N evenly spread frames and worst.png into SESSION/annotate_preview/",
    )
    p.add_argument(
        "--segmenter",
        choices=("auto", "nearest", "handseg"),
        default="auto",
        help="hand segmentation: nearest silhouette with a handseg fallback on flagged frames (auto), "
        "or one of them",
    )
    p.add_argument(
        "--refine",
        default="",
        metavar="NAMES",
        help="comma-separated joint angles refined around the glove ('default': MCP flexion/"
        "abduction and thumb TM; 'all': every angle, MAP with the glove as the prior at "
        "--glove-sigma-deg); empty = none",
    )
    p.add_argument(
        "--glove-sigma-deg",
        type=float,
        default=4.0,
        metavar="DEG",
        help="the glove's angle error after calibration (CyberGlove: a few degrees): with "
        "--refine the Gaussian prior of the refined angles around the glove's (0: bound / 2), "
        "with --calibrate-angles that of the calibration frames' angles",
    )
    p.add_argument("--refine-bound-deg", type=float, default=15.0, metavar="DEG")
    p.add_argument(
        "--max-residual-mm",
        type=float,
        default=7.0,
        metavar="MM",
        help="a fit with a larger RMS residual is flagged high_residual",
    )
    p.add_argument(
        "--hand-scale", type=float, default=1.0, metavar="S", help="hand model scale (the start)"
    )
    p.add_argument(
        "--calibrate",
        choices=("auto", "bones", "digits", "off"),
        default="auto",
        help="estimate the subject's hand and fit with it: every bone's length, the digit radii "
        "and the palm width from open-hand and flexed frames, their angles refined at "
        "--glove-sigma-deg (auto = bones); one length per digit from the open-hand frames "
        "(digits); or keep the model (off)",
    )
    p.add_argument(
        "--calibrate-angles",
        action="store_true",
        help="the hand calibration refines each open-hand frame's joint angles too, with the "
        "glove reading as the prior at --glove-sigma-deg (a glove error then bends a finger "
        "instead of resizing it)",
    )
    p.add_argument(
        "--surface-weight",
        type=float,
        default=0.0,
        metavar="W",
        help="with --refine: weight of the model's visible surface against the depth (0.5 helps "
        "on simulated depth; 0 = off)",
    )
    p.add_argument(
        "--common-abd-deg",
        type=float,
        default=10.0,
        metavar="DEG",
        help="with --refine: bound of the common MCP abduction turn (unobservable by the glove) "
        "the depth may add; 0 = none",
    )
    p.add_argument(
        "--limit", type=int, default=0, metavar="N", help="annotate only the first N frames"
    )
    p.add_argument(
        "--smooth",
        choices=("on", "off"),
        default="on",
        help="smooth the usable fits over time (a robust constant-velocity smoother whose "
        "process noise adapts to fast motion; dbtools.annotate.temporal), or keep each frame's "
        "own fit",
    )
    p.add_argument(
        "--glove-average",
        choices=("held", "off"),
        default="held",
        help="where the hand holds a posture (the readings' scatter is what --glove-sigma-deg "
        "makes), fit each frame with the mean glove reading of it and its three neighbours on "
        "each side (dbtools.annotate.calib_frames.held_glove); off: each frame's own reading",
    )
    p.add_argument(
        "--edge-fatten-px",
        default="0",
        metavar="PX|auto",
        help="the depth's edge fattening (px of the depth image; stereo matching bleeds a "
        "nearer part's depth this far onto the farther surface beside it): the calibration "
        "and the fits give that band the farther side's reading first; auto: from the camera "
        "info the recording holds (dbtools.annotate.sensor: 3 px at the matching resolution "
        "for a 7 x 7 census window, 0 for a camera that is not stereo); 0 (the default): off "
        "(measured in the README)",
    )
    p.add_argument(
        "--no-mcap",
        action="store_true",
        help="do not write SESSION/annotations.mcap (the annotations as Foxglove topics)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from dataclasses import asdict

    import numpy as np
    import pandas as pd

    from capture.session import SessionReader
    from dbtools import aligned as AL
    from dbtools.annotate.fit import FLAG_NAMES, FitParams
    from dbtools.annotate.refine import ALL_ANGLES, DEFAULT_REFINE
    from dbtools.annotate.runner import Annotator, annotate_frames, write_previews
    from dbtools.annotate.table import FILENAME, write_annotations
    from dbtools.handmodel import ANGLE_DOF, HandModel

    folder = Path(args.session)
    reader = SessionReader(folder)
    apath = folder / "aligned.parquet"
    if not apath.exists():
        raise UserError(f"{apath}: not found (run `handdb sync {folder}` first)")
    try:
        aligned = pd.read_parquet(apath)
    except Exception as e:
        raise DataError(f"{apath}: not a readable parquet file ({e})") from None
    AL.validate(aligned, str(apath))
    if args.refine.strip() == "default":
        refine = DEFAULT_REFINE
    elif args.refine.strip() == "all":
        refine = ALL_ANGLES
    else:
        refine = tuple(n.strip() for n in args.refine.split(",") if n.strip())
    bad = [n for n in refine if n not in ANGLE_DOF]
    if bad:
        raise UserError(f"--refine: unknown joint angle(s) {', '.join(bad)}")
    if args.preview < 0:
        raise UserError("--preview must be >= 0")
    try:
        model = HandModel(scale=args.hand_scale)
    except ValueError as e:
        raise UserError(f"--hand-scale: {e}") from None
    if not 0 <= args.surface_weight <= 5:
        raise UserError(f"--surface-weight must be in 0..5, got {args.surface_weight}")
    if not 0 <= args.glove_sigma_deg <= 20:
        raise UserError(f"--glove-sigma-deg must be in 0..20, got {args.glove_sigma_deg}")
    if not 0 <= args.common_abd_deg <= 30:
        raise UserError(f"--common-abd-deg must be in 0..30, got {args.common_abd_deg}")
    first = next(iter(reader.frames(color=False)), None)
    if first is None:
        raise DataError(f"{folder}: the session has no camera frames")
    intr = first.intrinsics
    fatten_px, fatten_why = _edge_fatten(args.edge_fatten_px, reader, intr)
    params = FitParams(
        edge_fatten_px=fatten_px,
        refine=refine,
        refine_bound_deg=args.refine_bound_deg,
        max_residual_mm=args.max_residual_mm,
        refine_common_abd_deg=args.common_abd_deg if refine else 0.0,
        refine_surface_weight=args.surface_weight,
        refine_prior_deg=args.glove_sigma_deg,
        refine_self_occlusion=True,
    )

    by_seq = {int(s): i for i, s in enumerate(aligned["frame_seq"].to_numpy())}
    angles = AL.angles_of(aligned)
    flags = aligned["flags"].to_numpy()
    fit_angles, n_held = _fit_angles(aligned, angles, flags, args)

    def angles_for(frame, i):
        j = by_seq.get(int(frame.seq))
        if j is None:
            return None, False
        return fit_angles[j], bool(flags[j] & AL.EXCLUDE_FLAGS)

    def frames(color: bool = True):
        for k, fr in enumerate(reader.frames(color=color)):
            if args.limit and k >= args.limit:
                return
            yield fr

    print(f"  edge fattening {fatten_px:.2f} px ({fatten_why})", file=sys.stderr)
    calibration = None
    if args.calibrate != "off":
        bones = args.calibrate in ("auto", "bones")
        calibration = _calibrate(
            reader,
            aligned,
            angles,
            flags,
            intr,
            model,
            args.limit,
            args.glove_sigma_deg if (args.calibrate_angles or bones) else 0.0,
            bones,
            args.glove_sigma_deg,
            fatten_px,
        )
        if calibration is not None:
            model = calibration.model
            f = calibration.factors
            print(
                f"  hand calibration from {len(calibration.frames)} frames: scale "
                f"{f['scale']:.3f}, digit lengths "
                + " ".join(f"{v:.3f}" for v in f["digit_length"].values())
                + f", palm width {f['palm_width']:.3f} (residual "
                f"{calibration.residual_before_mm:.2f} -> {calibration.residual_after_mm:.2f} mm)",
                file=sys.stderr,
            )
    if args.glove_average == "held":
        print(
            f"  glove reading averaged over held postures for {n_held} of {len(angles)} frames",
            file=sys.stderr,
        )
    annotator = Annotator(intr, model, params, segmenter=args.segmenter)

    def progress(i, res):
        if i % 50 == 0:
            print(f"  frame {i}: {'ok' if res.ok else res.message}", file=sys.stderr)

    rows = annotate_frames(
        frames(color=False), angles_for, annotator, progress=progress, smooth=args.smooth == "on"
    )
    if not rows:
        raise DataError(f"{folder}: no frames were annotated")
    meta = {
        "session": str(folder),
        "params": asdict(params),
        "segmenter": args.segmenter,
        "smooth": args.smooth,
        "glove_average": args.glove_average,
        "glove_held_frames": n_held,
        "edge_fatten": {"px": fatten_px, "from": fatten_why},
        "hand_scale": args.hand_scale,
        "hand_model": model.to_dict(),
        "calibration": None if calibration is None else calibration.to_dict(),
        "intrinsics": intr.to_dict(),
        "versions": _versions(),
    }
    out = write_annotations(folder / FILENAME, rows, meta)
    if calibration is not None:
        (folder / CALIBRATION_FILE).write_text(
            json.dumps({**calibration.to_dict(), "versions": meta["versions"]}, indent=2)
        )
    report = _truth_report(reader, rows, angles_for_rows(rows, by_seq, angles))
    if report is not None:
        (folder / TRUTH_FILE).write_text(json.dumps(report, indent=2))
        a = report.get("usable", {})
        if a.get("frames"):
            g = report.get("glove_only", {}).get("fingertips", {})
            print(
                f"  vs /sim/ground_truth ({TRUTH_FILE}, never used by the fit): fingertips p95 "
                f"{a['fingertips']['p95_mm']:.2f} mm (glove only on the true wrist: "
                f"{g.get('p95_mm') or float('nan'):.2f}), joints mean {a['joints']['mean_mm']:.2f} mm"
            )
    table = pd.DataFrame(rows)
    n_bad = int((~table["ok"]).sum())
    print(
        f"{out}: {len(table)} frames, {len(table) - n_bad} good, {n_bad} flagged "
        f"(excluded from builds by default)"
    )
    for bit, name in FLAG_NAMES.items():
        k = int(((table["flags"].to_numpy() & bit) != 0).sum())
        if k:
            print(f"  {name}: {k}")
    good = table[table["ok"]]
    if len(good):
        print(
            f"  residual (good fits): median {np.median(good['residual_mm']):.2f} mm, "
            f"fit time median {np.median(table['fit_ms']):.0f} ms"
        )
    if not args.no_mcap:
        from capture.annotations_mcap import FILENAME as MCAP_FILENAME
        from capture.annotations_mcap import write_annotations_mcap

        st = write_annotations_mcap(
            folder / MCAP_FILENAME, table, intr, frames(color=False), metadata=meta
        )
        print(
            f"  {st['path']}: {st['frames']} frames as Foxglove topics "
            f"({st['point_clouds']} hand point clouds; layout docs/foxglove-layout.json)"
        )
    if args.preview:
        paths = write_previews(frames(), table, folder / "annotate_preview", args.preview, intr)
        print(f"  previews: {len(paths)} images in {folder / 'annotate_preview'}")
    return 0


CALIBRATION_FILE = "hand_calibration.json"
TRUTH_FILE = "annotate_truth.json"


def _fit_angles(aligned, angles, flags, args):
    """The glove angles each frame is fitted with, and how many frames hold a posture: with
    ``--glove-average held`` the mean reading over the held stretch around a frame
    (``held_glove``; an excluded row breaks a stretch), elsewhere the frame's own reading."""
    import numpy as np

    from dbtools import aligned as AL
    from dbtools.annotate.calib_frames import held_glove

    if args.glove_average == "off":
        return angles, 0
    usable = (flags & AL.EXCLUDE_FLAGS) == 0
    mean, held = held_glove(
        np.where(usable[:, None], angles, np.nan),
        args.glove_sigma_deg,
        aligned["frame_time_ns"].to_numpy() * 1e-9,
    )
    return np.where(held[:, None], mean, angles), int(held.sum())


def angles_for_rows(rows, by_seq, angles):
    """(N, 21) the aligned glove angles of annotated rows (NaN where the frame has none)."""
    import numpy as np

    out = np.full((len(rows), angles.shape[1]), np.nan)
    for k, r in enumerate(rows):
        j = by_seq.get(int(r["frame_seq"]))
        if j is not None:
            out[k] = angles[j]
    return out


def _calibrate(
    reader,
    aligned,
    angles,
    flags,
    intr,
    model,
    limit,
    glove_sigma_deg=0.0,
    per_bone=False,
    stated_sigma_deg=4.0,
    edge_fatten_px=0.0,
):
    """The subject's hand from the session's open-hand (and, ``per_bone``, flexed) frames, or
    None when there are none.  Frames are chosen where the hand holds a posture, with the glove
    readings averaged over it (``calib_frames.held_calibration_frames`` at the glove's stated
    error ``stated_sigma_deg``)."""
    import numpy as np

    from dbtools import aligned as AL
    from dbtools.annotate.calib_frames import held_calibration_frames
    from dbtools.annotate.calibrate import calibrate_from_depth
    from dbtools.annotate.fit import FitParams

    seqs = aligned["frame_seq"].to_numpy()
    usable = (flags & AL.EXCLUDE_FLAGS) == 0
    a = np.where(usable[:, None], angles, np.nan)  # an excluded row breaks a held stretch
    pick, held = held_calibration_frames(
        a,
        stated_sigma_deg,
        usable,
        aligned["frame_time_ns"].to_numpy() * 1e-9,
        per_bone=per_bone,
    )
    want = {int(seqs[i]): held[k] for k, i in enumerate(pick)}
    samples = []
    for k, fr in enumerate(reader.frames(color=False)):
        if limit and k >= limit:
            break
        if int(fr.seq) in want:
            samples.append((int(fr.seq), np.asarray(fr.depth), want[int(fr.seq)]))
    if not samples:
        return None
    cal = calibrate_from_depth(
        intr,
        samples,
        model,
        params=FitParams(edge_fatten_px=edge_fatten_px),
        glove_sigma_deg=glove_sigma_deg,
        per_bone=per_bone,
    )
    return cal if cal.frames else None


def _edge_fatten(arg: str, reader, intr) -> tuple[float, str]:
    """``--edge-fatten-px``: a number, or ``auto`` (from the recording's camera info)."""
    from dbtools.annotate.sensor import sensor_edge_fatten

    text = str(arg).strip().lower()
    if text != "auto":
        try:
            px = float(text)
        except ValueError:
            raise UserError(f"--edge-fatten-px: {arg!r} is neither a number nor auto") from None
        if not 0 <= px <= 20:
            raise UserError(f"--edge-fatten-px must be in 0..20, got {px:g}")
        return px, "given (--edge-fatten-px)" if px else "off (--edge-fatten-px 0)"
    info = reader.camera_info()
    try:
        return sensor_edge_fatten(info, intr.width, intr.fx)
    except ValueError as e:
        raise DataError(f"{reader.path}: {e}; pass --edge-fatten-px") from None


def _truth_report(reader, rows, glove_angles):
    """The end-to-end error against /sim/ground_truth, or None for a session without it."""
    import numpy as np

    from dbtools.annotate.truth import truth_report
    from dbtools.handmodel import HandModel

    gt_meta = reader.manifest.get("ground_truth")
    if not gt_meta:
        return None
    truth = reader.ground_truth()
    hand = ((gt_meta.get("subject") or {}).get("hand") or {}).get("model")
    model = HandModel.from_dict(hand) if hand else HandModel()
    from dbtools.annotate.table import EXCLUDE_FLAGS

    joints = np.array(
        [[r[f"c_{n}_{a}"] for n in POINT_NAMES for a in "xyz"] for r in rows], dtype=float
    )
    rep = truth_report(
        np.array([r["frame_seq"] for r in rows]),
        joints.reshape(-1, 20, 3),
        np.array([(int(r["flags"]) & EXCLUDE_FLAGS) == 0 for r in rows]),
        truth.frame_seq,
        truth.poses,
        model,
        glove_angles,
    )
    rep["subject_hand"] = gt_meta.get("subject")
    rep["note"] = "written for reporting only; the estimation never reads the ground truth"
    return rep


def _versions() -> dict:
    from dbtools.provenance import versions

    return versions("open3d", "numpy")
