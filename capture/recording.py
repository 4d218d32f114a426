"""Resolve a recording request (flags + rig.toml) into daemon specs and run the supervisor.

Config (``rig.toml``), every key optional; command-line flags override it::

    [camera]
    source = "sim"          # oak | sim | replay:PATH
    fps = 30
    width = 640
    height = 480
    color_format = "jpeg"   # or png (lossless)
    jpeg_quality = 90
    [glove]
    kind = "none"           # cyberglove[:PORT] | 5dt | sim | none
    rate_hz = 100
    [sim]
    realtime = true
    seed = 0
    drop_prob = 0.0
    jitter_ns = 0
    glove_drift_ppm = 40.0          # injected glove clock drift (the emulator picks the offset;
                                    # both are stored as ground truth for sync)
    glove_latency_ms = 0.0          # injected fixed transport latency of the glove: the device-clock
                                    # mapping cannot see it, so sync must find it
    hand = "model"                  # the subject's hand: "model" (the annotation model's own) or
                                    # "random" (bone lengths +-10 %, radii +-20 %, palm width, smooth
                                    # surface: capture.sim_hand), stored with the ground truth
    hand_scale = 1.0                # the subject's overall hand size
    depth_noise = "gaussian"        # "gaussian" (z^2 noise, edge dropout) or "stereo" (OAK-like
                                    # block matching: capture.sim_stereo)
    [session]
    duration_s = 60
    protocol = "capture/protocols/xu_eight_postures.toml"
"""

from __future__ import annotations

import copy
import os
import shutil
import signal
import sys
from pathlib import Path

from capture.protocol import Protocol, build_motion, default_prompts, prompts_from_motion, read_toml
from capture.supervisor import DaemonSpec, Supervisor
from dbtools import validate as V
from dbtools.errors import UserError

DEFAULTS = {
    "camera": {
        "source": "sim",
        "fps": 30.0,
        "width": 640,
        "height": 480,
        "color_format": "jpeg",
        "jpeg_quality": 90,
    },
    "glove": {"kind": "none", "rate_hz": 100.0},
    "sim": {
        "realtime": True,
        "seed": 0,
        "drop_prob": 0.0,
        "jitter_ns": 0,
        "glove_drift_ppm": 40.0,
        "glove_latency_ms": 0.0,
        "hand": "model",
        "hand_scale": 1.0,
        "depth_noise": "gaussian",
    },
    "session": {"duration_s": None, "protocol": None},
}


def load_config(path: str | Path | None) -> dict:
    """DEFAULTS updated by the TOML file ``path`` (unknown sections/keys are refused)."""
    cfg = copy.deepcopy(DEFAULTS)
    if path is None:
        return cfg
    p = Path(path)
    d = read_toml(p, "config")
    for sec, vals in d.items():
        if sec not in cfg or not isinstance(vals, dict):
            raise UserError(f"{p}: unknown section [{sec}] (known: {', '.join(cfg)})")
        for k, v in vals.items():
            if k not in cfg[sec]:
                raise UserError(f"{p}: unknown key {sec}.{k} (known: {', '.join(cfg[sec])})")
            cfg[sec][k] = v
    return cfg


#: (section, key) -> (check, keyword arguments); every config value is checked with its range
_CHECKS = {
    ("camera", "fps"): (V.number, {"lo": 0, "hi": 1000, "lo_open": True}),
    ("camera", "width"): (V.number, {"lo": 16, "hi": 8192, "integer": True}),
    ("camera", "height"): (V.number, {"lo": 16, "hi": 8192, "integer": True}),
    ("camera", "jpeg_quality"): (V.number, {"lo": 1, "hi": 100, "integer": True}),
    ("glove", "rate_hz"): (V.number, {"lo": 1, "hi": 200}),
    ("sim", "realtime"): (V.boolean, {}),
    ("sim", "seed"): (V.number, {"lo": 0, "hi": 2**32 - 1, "integer": True}),
    ("sim", "drop_prob"): (V.number, {"lo": 0, "hi": 1, "hi_open": True}),
    ("sim", "jitter_ns"): (V.number, {"lo": 0, "hi": 1e9, "integer": True}),
    ("sim", "glove_drift_ppm"): (V.number, {"lo": -10000, "hi": 10000}),
    ("sim", "glove_latency_ms"): (V.number, {"lo": 0, "hi": 10000}),
    ("sim", "hand_scale"): (V.number, {"lo": 0, "hi": 5, "lo_open": True}),
    ("session", "duration_s"): (V.number, {"lo": 0, "hi": 1e7, "lo_open": True, "optional": True}),
}


def validate_config(cfg: dict, names: dict[tuple[str, str], str] | None = None) -> dict:
    """Check every value of ``cfg`` (types and ranges) in place; UserError naming the first bad one.

    ``names`` maps (section, key) to what the message calls it (a flag such as ``--fps``, or
    ``rig.toml: camera.fps``); by default ``section.key``.
    """
    names = names or {}
    for (sec, key), (check, kw) in _CHECKS.items():
        label = names.get((sec, key), f"{sec}.{key}")
        cfg[sec][key] = check(label, cfg[sec][key], **kw)
    label = names.get(("camera", "color_format"), "camera.color_format")
    V.choice(label, cfg["camera"]["color_format"], ("jpeg", "png"))
    for sec, key in (("camera", "source"), ("glove", "kind")):
        if not isinstance(cfg[sec][key], str):
            raise UserError(f"{names.get((sec, key), f'{sec}.{key}')} must be a string")
    proto = cfg["session"]["protocol"]
    if proto is not None and not isinstance(proto, str):
        raise UserError(f"{names.get(('session', 'protocol'), 'session.protocol')} must be a path")
    return cfg


def check_out_dir(out: Path) -> None:
    """OUT must be a new or empty directory in a writable place."""
    if out.exists():
        if not out.is_dir():
            raise UserError(f"{out}: exists and is not a directory")
        if any(out.iterdir()):
            raise UserError(f"{out}: exists and is not empty; choose a new session folder")
    V.writable_place("session folder", out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{out}: cannot create the session folder: {e.strerror or e}") from None


def parse_camera(s: str) -> str:
    if s in ("oak", "sim") or (s.startswith("replay:") and len(s) > 7):
        return s
    raise UserError(f"unknown camera source {s!r}: use oak, sim or replay:PATH")


def parse_glove(s: str) -> tuple[str, str | None]:
    kind, _, port = s.partition(":")
    if kind not in ("cyberglove", "5dt", "sim", "none"):
        raise UserError(f"unknown glove {s!r}: use cyberglove[:PORT], 5dt, sim or none")
    if port and kind != "cyberglove":
        raise UserError(f"glove {kind} takes no port (got {s!r})")
    return kind, port or None


def plan(cfg: dict, out: Path) -> tuple[list[DaemonSpec], float | None, list, dict | None]:
    """Daemon specs, duration (s, None = until stopped), prompts and ground truth for a config."""
    cam, glove, sim, ses = cfg["camera"], cfg["glove"], cfg["sim"], cfg["session"]
    source = parse_camera(str(cam["source"]))
    gkind, gport = parse_glove(str(glove["kind"]))
    if source.startswith("replay:"):
        from capture.replay import check_replayable

        check_replayable(source[len("replay:") :])
    simulated = source == "sim" or gkind == "sim"
    proto = Protocol.load(ses["protocol"]) if ses.get("protocol") else None
    duration = ses.get("duration_s")
    motion_spec = None
    if simulated:
        seed = int(sim["seed"])
        if proto is not None:
            motion_spec = {
                "kind": "protocol",
                "protocol": {
                    "name": proto.name,
                    "step": proto.steps,
                    "init": proto.init,
                    "closing_init": proto.closing_init,
                },
                "file": proto.source,
                "seed": seed,
            }
        else:
            motion_spec = {"kind": "session", "duration_s": float(duration or 30.0), "seed": seed}
    if duration is None:
        duration = proto.duration_s() if proto is not None else (30.0 if simulated else None)
    if duration is not None and float(duration) <= 0:
        raise UserError(f"--duration must be > 0, got {duration}")
    t0_ns = end_ns = None  # chosen by the supervisor once every daemon is ready
    if proto is not None:
        _keys, prompts = proto.keyframes(int(sim["seed"]))
    elif simulated:
        prompts = prompts_from_motion(build_motion(motion_spec))
    else:
        prompts = default_prompts(
            float(duration) if duration else 1e9, closing_init=duration is not None
        )
    if duration is not None:
        prompts = [p for p in prompts if p.t_s < float(duration)]
    daemons = []
    if source:
        spec = {
            "source": source,
            "t0_ns": t0_ns,
            "end_ns": end_ns,
            "config": cfg,
            "color_format": cam["color_format"],
            "jpeg_quality": cam["jpeg_quality"],
        }
        if source == "sim":
            spec["motion"] = motion_spec
            spec["sim"] = {
                "fps": float(cam["fps"]),
                "width": int(cam["width"]),
                "height": int(cam["height"]),
                "realtime": bool(sim["realtime"]),
                "drop_prob": float(sim["drop_prob"]),
                "jitter_ns": int(sim["jitter_ns"]),
                "seed": int(sim["seed"]),
                **sim_subject(sim),
            }
        elif source == "oak":
            spec["oak"] = {
                "fps": float(cam["fps"]),
                "width": int(cam["width"]),
                "height": int(cam["height"]),
            }
        daemons.append(
            DaemonSpec(
                "camera",
                spec,
                lambda sp: [sys.executable, "-m", "capture.camera_daemon", str(sp)],
                restart=source == "oak",
                self_terminating=source == "sim" and not sim["realtime"],
            )
        )
    truth = None
    if gkind != "none":
        from capture.glove_link import glove_daemon_spec

        daemons.append(glove_daemon_spec(gkind, gport, cfg, t0_ns, end_ns, motion_spec))
    if simulated:
        truth = {
            "motion": motion_spec,
            **({"subject": sim_subject(sim)} if source == "sim" else {}),
            "t0_ns": None,
            "glove_clock": (
                {
                    "drift_ppm": float(sim["glove_drift_ppm"]),
                    "note": "the emulator's offset/boot instant are in glove.mcap "
                    "metadata glove_clock_truth (SessionReader.ground_truth)",
                }
                if gkind == "sim"
                else {}
            ),
        }
    return daemons, None if duration is None else float(duration), prompts, truth


def sim_subject(sim: dict) -> dict:
    """The simulated subject's hand and depth errors of the ``[sim]`` options:
    ``{"hand": SubjectHand dict or None, "stereo": StereoNoise dict or None}``."""
    from capture.sim_hand import subject_hand
    from capture.sim_stereo import StereoNoise

    kind = str(sim["depth_noise"])
    if kind not in ("gaussian", "stereo"):
        raise UserError(f"sim.depth_noise must be gaussian or stereo, got {kind!r}")
    try:
        hand = subject_hand(sim["hand"], int(sim["seed"]) + 1009, float(sim["hand_scale"]))
    except (ValueError, TypeError) as e:
        raise UserError(f"sim.hand / sim.hand_scale: {e}") from None
    return {
        "hand": None if hand is None else hand.to_dict(),
        "stereo": StereoNoise().to_dict() if kind == "stereo" else None,
    }


def record(out: Path, cfg: dict, allow_missing: bool = False) -> int:
    """Record one session into the new folder ``out``; 0 or UserError with the reason.

    A recording that never started (a device that did not open, Ctrl-C during start-up,
    no space) leaves no folder behind that would block the name: what it created is removed.
    """
    validate_config(cfg)
    daemons, duration, prompts, truth = plan(cfg, out)
    existed = out.exists()
    check_out_dir(out)
    sup = Supervisor(out, cfg, daemons, duration, prompts, truth, allow_missing=allow_missing)

    # after the supervisor: it has stopped, we are tidying up
    old = {s: signal.signal(s, say_already_stopping) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            code = sup.run()
        except BaseException:
            if not sup.started:
                _remove_unstarted(out, existed)
            raise
        if sup.failure is None:
            return code
        msg = sup.failure
        if not sup.started:
            _remove_unstarted(out, existed)
            msg += f" ({out} {'emptied' if existed else 'removed'})"
        raise UserError(msg, exit_code=code)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def say_already_stopping(signum, _frame) -> None:
    """Signal handler once the recording is stopping or has stopped: a further Ctrl-C only
    says so."""
    try:
        os.write(2, f"!!! {signal.Signals(signum).name} again: already stopping\n".encode())
    except OSError:
        pass


def _remove_unstarted(out: Path, existed: bool) -> None:
    """Remove what a recording that never started put into ``out`` (the folder too if it made it)."""
    try:
        if not existed:
            shutil.rmtree(out)
            return
        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                os.unlink(child)
    except OSError:
        pass
