"""How the supervisor starts the glove daemon of ``glove/`` (issue 3) for ``handdb record``.

The glove package owns the driver, the pty emulator and the daemon; this module only
builds the daemon's spec and command line, and for ``--glove sim`` passes the shared
motion timeline (same Motion spec, same ``t0_ns``) and the injected clock offset/drift.
The emulator calls its pose source with the time since *its own* start, so the glove
daemon's source must evaluate ``build_motion(spec["motion"])`` at
``emulator.t0_ns + t - spec["t0_ns"]`` for camera and glove to show the same hand at the
same host instant; it should store what it injected in a ``glove_clock_truth`` metadata
record (read by ``SessionReader.ground_truth``).
"""

from __future__ import annotations

import importlib.util
import sys

from capture.supervisor import DaemonSpec
from dbtools.errors import UserError


def glove_daemon_spec(kind: str, port: str | None, cfg: dict, t0_ns: int, end_ns: int | None,
                      motion_spec: dict | None) -> DaemonSpec:
    """The DaemonSpec for glove ``kind`` (cyberglove, 5dt, sim)."""
    if importlib.util.find_spec("glove.daemon") is None:
        raise UserError(f"--glove {kind}: the glove daemon (glove/daemon.py) is not available in this "
                        "installation; record with --glove none")
    sim = cfg["sim"]
    spec = {"kind": kind, "port": port, "rate_hz": float(cfg["glove"]["rate_hz"]), "t0_ns": t0_ns,
            "end_ns": end_ns, "config": cfg}
    if kind == "sim":
        spec.update(motion=motion_spec, clock_offset_ns=int(sim["glove_offset_ns"]),
                    clock_drift_ppm=float(sim["glove_drift_ppm"]), seed=int(sim["seed"]))
    return DaemonSpec("glove", spec, lambda sp: [sys.executable, "-m", "glove.daemon", str(sp)],
                      restart=kind != "sim")
