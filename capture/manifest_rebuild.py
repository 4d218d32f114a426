"""Rebuild a session's ``manifest.json`` from what the files themselves say.

The manifest is a convenience, not the only copy of anything: every device MCAP names its
device (``device`` metadata) and carries the rig configuration (``rig`` metadata), the
supervisor's file holds the ground-truth record of a simulated session and the ``start`` and
``prompt`` events, and ``config.json`` holds the resolved configuration.  When the manifest
is deleted, empty, not JSON or not a JSON object, :func:`rebuild_manifest` puts one together
from those, so that no intact recording is blocked by it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from mcap.records import Channel, Message, Metadata

from capture import messages as M
from capture.mcap_scan import iter_records
from capture.session import FORMAT, FORMAT_VERSION
from dbtools.errors import DataError

SUPERVISOR_FILE = "supervisor.mcap"
_RESTART = re.compile(r"^(?P<dev>.+?)(?:-(?P<n>\d+))?\.mcap$")


def _read_file(path: Path) -> tuple[dict[str, dict], list[dict]]:
    """(metadata records by name, decoded /events) of one MCAP; tolerant of damage."""
    meta: dict[str, dict] = {}
    events: list[dict] = []
    channels: dict[int, str] = {}
    try:
        for r in iter_records(path):
            if isinstance(r, Metadata):
                meta.setdefault(r.name, dict(r.metadata))
            elif isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message) and channels.get(r.channel_id) == M.TOPIC_EVENTS:
                try:
                    ev = json.loads(r.data)
                except ValueError:
                    continue
                if isinstance(ev, dict):
                    events.append(ev)
    except DataError:
        pass  # an empty or foreign file: it names no device
    return meta, events


def _json_dict(text: str | None) -> dict | None:
    try:
        d = json.loads(text) if text else None
    except ValueError:
        return None
    return d if isinstance(d, dict) else None


def rebuild_manifest(session: str | Path) -> dict:
    """A manifest for ``session`` built from its MCAP files and ``config.json``."""
    p = Path(session)
    devices: dict[str, list[tuple[int, str]]] = {}
    config = _json_dict((p / "config.json").read_text()) if (p / "config.json").is_file() else None
    ground_truth = None
    t0_ns = end_ns = None
    prompts: list[dict] = []
    version = None
    sources = []
    for f in sorted(p.glob("*.mcap")):
        meta, events = _read_file(f)
        version = version or meta.get("device", {}).get("handdb_version")
        if config is None:
            config = _json_dict(meta.get("rig", {}).get("config_json"))
        m = _RESTART.match(f.name)
        dev = meta.get("device", {}).get("device_name") or (m.group("dev") if m else f.stem)
        if dev == "supervisor" or f.name == SUPERVISOR_FILE:
            ground_truth = _json_dict(meta.get("ground_truth", {}).get("json"))
            for ev in events:
                if ev.get("kind") == "start":
                    t0_ns, end_ns = ev.get("t0_ns"), ev.get("end_ns")
                elif ev.get("kind") == "prompt" and "t_start_s" in ev:
                    prompts.append(
                        {
                            "t_s": ev.get("t_shown_s", ev["t_start_s"]),
                            "t_end_s": ev.get("t_end_s", ev["t_start_s"]),
                            "label": ev.get("label", ""),
                            "text": ev.get("message", ""),
                            "t_hold_s": ev["t_start_s"],
                        }
                    )
            sources.append(f.name)
            continue
        n = int(m.group("n")) if m and m.group("n") else 0
        devices.setdefault(dev, []).append((n, f.name))
        sources.append(f.name)
    if not sources:
        raise DataError(f"{p}: no MCAP files to rebuild a manifest from; not a session")
    if ground_truth is not None and t0_ns is not None:
        ground_truth.setdefault("t0_ns", t0_ns)
    if t0_ns is None and ground_truth is not None:
        t0_ns = ground_truth.get("t0_ns")
    man = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "handdb_version": version,
        "t0_ns": t0_ns,
        "end_ns": end_ns,
        "config": config or {},
        "supervisor_file": SUPERVISOR_FILE if (p / SUPERVISOR_FILE).exists() else None,
        "prompts": prompts,
        "state": "interrupted",
        "stop_reason": None,
        "devices": {
            dev: {
                "files": [name for _n, name in sorted(files)],
                "state": "interrupted",
                "restarts": len(files) - 1,
                "exit_codes": [],
                "status": {},
                "source": "",
            }
            for dev, files in sorted(devices.items())
        },
        "rebuilt_from": sources,
    }
    for dev in configured_devices(man["config"]):
        if dev not in man["devices"]:  # configured, but its file is gone: say so, never drop it
            man["devices"][dev] = {"files": [f"{dev}.mcap"], "state": "lost", "exit_codes": []}
    if ground_truth:
        man["ground_truth"] = ground_truth
    return man


def configured_devices(config: dict) -> list[str]:
    """The device daemons a recording with ``config`` runs (camera, glove)."""
    out = []
    cam = config.get("camera", {}) if isinstance(config, dict) else {}
    glove = config.get("glove", {}) if isinstance(config, dict) else {}
    if isinstance(cam, dict) and cam.get("source"):
        out.append("camera")
    if isinstance(glove, dict) and str(glove.get("kind", "none")).split(":")[0] not in ("", "none"):
        out.append("glove")
    return out
