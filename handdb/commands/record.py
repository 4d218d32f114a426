"""``handdb record OUT``: record a session (camera + glove daemons under a supervisor)."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "record", help="record a session: camera and glove daemons into a session folder"
    )
    p.add_argument("out", type=Path, help="new (or empty) session folder")
    p.add_argument("--camera", help="oak | sim | replay:PATH (default: config, else sim)")
    p.add_argument(
        "--glove", help="cyberglove[:PORT] | 5dt | sim | none (default: config, else none)"
    )
    p.add_argument(
        "--duration",
        type=float,
        help="seconds to record (default: protocol length; "
        "30 s for simulated sessions; until Ctrl-C otherwise)",
    )
    p.add_argument("--config", type=Path, help="rig.toml (flags override it)")
    p.add_argument("--protocol", type=Path, help="guided protocol TOML (capture/protocols/*.toml)")
    p.add_argument("--fps", type=float, help="camera frame rate")
    p.add_argument("--png", action="store_true", help="store color as lossless PNG instead of JPEG")
    p.add_argument(
        "--fast",
        action="store_true",
        help="simulated camera as fast as possible instead of real time (camera sim only)",
    )
    p.add_argument("--seed", type=int, help="seed of the simulated motion")
    p.add_argument(
        "--drop-prob", type=float, help="simulated camera: probability of dropping a frame"
    )
    p.add_argument("--jitter-ns", type=int, help="simulated camera: timestamp jitter (std, ns)")
    p.add_argument(
        "--allow-missing-device",
        action="store_true",
        help="record the other devices when one does not start (default: abort)",
    )
    p.set_defaults(func=run)


#: flag -> (config section, key): a bad value is reported under the flag's name
FLAGS = {
    "duration": ("session", "duration_s"),
    "fps": ("camera", "fps"),
    "seed": ("sim", "seed"),
    "drop_prob": ("sim", "drop_prob"),
    "jitter_ns": ("sim", "jitter_ns"),
}


def run(args) -> int:
    from capture.recording import load_config, parse_camera, parse_glove, record, validate_config

    cfg = load_config(args.config)
    where = f"{args.config}: " if args.config else ""
    names = {(sec, key): f"{where}{sec}.{key}" for sec in cfg for key in cfg[sec]}
    if args.camera is not None:
        cfg["camera"]["source"] = parse_camera(args.camera)
    if args.glove is not None:
        parse_glove(args.glove)
        cfg["glove"]["kind"] = args.glove
    if args.protocol is not None:
        cfg["session"]["protocol"] = str(args.protocol)
    if args.png:
        cfg["camera"]["color_format"] = "png"
    if args.fast:
        cfg["sim"]["realtime"] = False
    for flag, (sec, key) in FLAGS.items():
        if getattr(args, flag) is not None:
            cfg[sec][key] = getattr(args, flag)
            names[(sec, key)] = "--" + flag.replace("_", "-")
    validate_config(cfg, names)
    try:
        return record(args.out, cfg, allow_missing=args.allow_missing_device)
    finally:
        # the recording has stopped and the process is on its way out: a Ctrl-C pressed now
        # (a second or third press) must not turn the exit into a KeyboardInterrupt
        _late_signals_only_say_so()


def _late_signals_only_say_so() -> None:
    import atexit
    import signal

    from capture.recording import say_already_stopping

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, say_already_stopping)
    # the interpreter's shutdown puts the default action back for Python handlers (any thread
    # may take a process signal, so blocking it in this one is not enough), but it keeps an
    # ignored one: from the first exit handler on (the last registered runs first) a late
    # press is ignored
    atexit.register(_ignore, (signal.SIGINT, signal.SIGTERM))


def _ignore(signals) -> None:
    import signal

    for s in signals:
        signal.signal(s, signal.SIG_IGN)
