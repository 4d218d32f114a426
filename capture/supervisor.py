"""The recording supervisor: one daemon process per device, prompts, status line, manifest.

Each device daemon writes its own MCAP file, so one device's crash cannot damage
another's.  The supervisor starts them, shows the prompts (logged as events in
``supervisor.mcap``), prints a live status line, rewrites ``manifest.json``
atomically every 2 s, restarts a daemon that died (new file, ``camera-1.mcap``, ...)
when its device answers again, and on Ctrl-C / SIGTERM / disk full stops every
daemon so that each finishes its file.  Daemons get SIGTERM if the supervisor
itself dies (``PR_SET_PDEATHSIG``).

Faults end a recording with one line and a non-zero exit instead of a traceback:
a device that does not start aborts it (unless ``allow_missing``), a full disk stops
it (every daemon finishes what it can; a small reserve file is released so the final
manifest fits), and a daemon that dies is reported with its real reason (its own
message, the signal that killed it, or the exception it ended with).  While it runs
the supervisor holds the session lock (:mod:`capture.session_lock`).
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

from capture import messages as M
from capture.diskio import is_disk_full, write_atomic
from capture.mcap_scan import scan
from capture.mcap_writer import McapDeviceWriter
from capture.protocol import Prompt
from capture.session import FORMAT, FORMAT_VERSION, write_manifest
from capture.session_lock import SessionLock
from dbtools.errors import DataError

SUPERVISOR_FILE = "supervisor.mcap"
DISK_WARN_BYTES = 2 * 1024**3
DISK_STOP_BYTES = 300 * 1024**2
RESERVE_BYTES = 4 * 1024**2  # released when the disk fills, so that the final writes fit


def _pdeathsig() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class DaemonSpec:
    """A device daemon: ``argv(file_name, spec_path)`` builds its command line; ``spec`` is the
    JSON it reads; ``restart`` says whether to start it again after it dies."""

    name: str
    spec: dict
    argv: Callable[[Path], list[str]]
    restart: bool = True
    self_terminating: bool = False  # ends by itself after end_ns (fast simulation): wait for it
    files: list[str] = field(default_factory=list)
    proc: subprocess.Popen | None = None
    state: str = "pending"
    restarts: int = 0
    exit_codes: list[int] = field(default_factory=list)
    next_restart: float = 0.0
    log_offset: int = 0  # where this incarnation's output starts in logs/NAME.log
    reason: str = ""  # why it last ended, when it failed


class Supervisor:
    """Run ``daemons`` into ``session`` until ``end_ns`` (host monotonic) or a stop request."""

    def __init__(
        self,
        session: Path,
        config: dict,
        daemons: list[DaemonSpec],
        duration_s: float | None,
        prompts: list[Prompt],
        ground_truth: dict | None = None,
        out: TextIO | None = None,
        disk_warn_bytes: int = DISK_WARN_BYTES,
        disk_stop_bytes: int = DISK_STOP_BYTES,
        max_restarts: int = 20,
        allow_missing: bool = False,
    ) -> None:
        self.session = Path(session)
        self.config = config
        self.daemons = daemons
        self.duration_s = duration_s
        self.t0_ns: int | None = None  # chosen once every daemon has opened its device
        self.end_ns: int | None = None
        self.prompts = sorted(prompts, key=lambda p: p.t_s)
        self.ground_truth = ground_truth
        self.out = out or sys.stderr
        try:  # on a small disk (an SD card, a test tmpfs) the limits scale with its size
            total = shutil.disk_usage(self.session if self.session.exists() else ".").total
        except OSError:
            total = disk_warn_bytes * 10
        self.disk_warn = disk_warn_bytes
        self.disk_stop = disk_stop_bytes
        if disk_warn_bytes == DISK_WARN_BYTES:
            self.disk_warn = min(disk_warn_bytes, total // 5)
        if disk_stop_bytes == DISK_STOP_BYTES:
            self.disk_stop = min(disk_stop_bytes, total // 50)
        self.max_restarts = max_restarts
        self.allow_missing = allow_missing
        #: one line saying why the recording failed (None = it did not); set by run()
        self.failure: str | None = None
        self.failure_code = 0
        self.disk_full = False
        self.interrupts = 0
        self._reserve = self.session / ".reserve"
        self._manifest_error: str | None = None
        self.status_dir = self.session / ".status"
        self.log_dir = self.session / "logs"
        self._stop_reason: str | None = None
        self._warned_disk = False
        self.manifest: dict = {}

    # ------------------------------------------------------------------ helpers
    def _event(self, kind: str, message: str, **fields) -> None:
        t = time.monotonic_ns()
        try:
            self.writer.write_json(M.TOPIC_EVENTS, M.event(kind, message, **fields), t, t)
        except (OSError, ValueError) as e:
            if isinstance(e, OSError) and is_disk_full(e):
                self._on_disk_full(f"could not log event {kind}")
            elif not self.disk_full:
                print(f"\nhanddb record: could not log event {kind}: {e}", file=self.out)

    def _say(self, text: str) -> None:
        prefix = "\r\033[K" if self.out.isatty() else ""
        print(f"{prefix}{text}", file=self.out, flush=True)

    def _start(self, d: DaemonSpec) -> None:
        n = len(d.files)
        fname = f"{d.name}.mcap" if n == 0 else f"{d.name}-{n}.mcap"
        d.files.append(fname)
        spec = dict(
            d.spec,
            session=str(self.session),
            file=fname,
            status_file=str(self.status_dir / f"{d.name}.json"),
            go_file=str(self.status_dir / "go.json"),
        )
        spec_path = self.status_dir / f"{d.name}.spec.json"
        write_atomic(spec_path, json.dumps(spec))
        log = open(self.log_dir / f"{d.name}.log", "ab")
        d.log_offset = log.tell()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # its own session: a Ctrl-C in the terminal reaches only the supervisor, which stops the
        # daemons with one SIGTERM each (a second Ctrl-C could otherwise kill a daemon that is
        # finishing its file, or exiting); PR_SET_PDEATHSIG still ends it if the supervisor dies
        d.proc = subprocess.Popen(
            d.argv(spec_path),
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=_pdeathsig,
            start_new_session=True,
            env=env,
        )
        log.close()
        d.state = "recording"
        self._event(
            "daemon_start",
            f"{d.name} daemon started (pid {d.proc.pid}) -> {fname}",
            device=d.name,
            pid=d.proc.pid,
            file=fname,
        )

    def _status(self, name: str) -> dict:
        try:
            return json.loads((self.status_dir / f"{name}.json").read_text())
        except (OSError, ValueError):
            return {}

    def _log_tail(self, name: str, n: int = 400) -> str:
        try:
            return (self.log_dir / f"{name}.log").read_bytes()[-n:].decode(errors="replace").strip()
        except OSError:
            return ""

    def _death_reason(self, d: DaemonSpec, code: int) -> str:
        """Why a daemon ended: its own last message, the signal that killed it, or its exception."""
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"killed by {name}"
        try:
            with open(self.log_dir / f"{d.name}.log", "rb") as f:
                f.seek(d.log_offset)
                lines = f.read()[-20000:].decode(errors="replace").splitlines()
        except OSError:
            lines = []
        lines = [ln.strip() for ln in lines if ln.strip()]
        prefix = f"{d.name} daemon:"
        own = [ln for ln in lines if ln.startswith(prefix)]
        if own:
            return own[-1][len(prefix) :].strip()
        if lines and any(ln.startswith("Traceback") for ln in lines):
            return lines[-1]  # the exception line that ends a traceback
        exc = [ln for ln in lines if "Error" in ln.split(":")[0]]
        if exc:
            return exc[-1]
        return f"no message (see logs/{d.name}.log)"

    def _on_disk_full(self, what: str) -> None:
        """The disk is full: release the reserve, stop every daemon (each finishes its file)."""
        if not self.disk_full:
            self.disk_full = True
            self._release_reserve()
            self._say(f"!!! {what}: disk full, stopping and finishing every file")
            self.request_stop("disk full")
            self._event("disk_full", f"disk full: {what}")

    def _make_reserve(self) -> None:
        total = shutil.disk_usage(self.session).total
        size = int(min(RESERVE_BYTES, total // 100))
        try:
            fd = os.open(self._reserve, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError:
            return
        try:
            os.posix_fallocate(fd, 0, size)
        except OSError:
            pass  # no room even for the reserve: the first write will say so
        finally:
            os.close(fd)

    def _release_reserve(self) -> None:
        try:
            self._reserve.unlink()
        except OSError:
            pass

    def _write_manifest(self, state: str, final: bool = False) -> None:
        devices = {}
        for d in self.daemons:
            entry = {
                "files": list(d.files),
                "state": d.state,
                "restarts": d.restarts,
                "exit_codes": list(d.exit_codes),
                "status": self._status(d.name),
                "source": d.spec.get("source", d.spec.get("kind", "")),
            }
            if final:
                entry["file_info"] = {}
                for f in d.files:
                    p = self.session / f
                    if not p.exists():
                        entry["file_info"][f] = {"missing": True}
                        continue
                    try:
                        rep = scan(p)
                    except DataError as e:
                        entry["file_info"][f] = {"bytes": p.stat().st_size, "error": str(e)}
                    else:
                        entry["file_info"][f] = {
                            "bytes": rep.size,
                            "finished": rep.finished,
                            "messages": rep.messages,
                            "per_topic": rep.per_topic,
                            "error": rep.error,
                        }
            devices[d.name] = entry
        self.manifest.update(
            state=state,
            devices=devices,
            updated_unix_ns=time.time_ns(),
            updated_monotonic_ns=time.monotonic_ns(),
            stop_reason=self._stop_reason,
        )
        try:
            write_manifest(self.session, self.manifest)
            self._manifest_error = None
        except OSError as e:
            self._manifest_error = f"{e.strerror or e}"
            if is_disk_full(e):
                self._on_disk_full(f"could not update manifest.json: {e.strerror or e}")
            else:
                self._say(f"!!! could not update manifest.json: {e.strerror or e}")

    # ------------------------------------------------------------------ main loop
    def request_stop(self, reason: str) -> None:
        if self._stop_reason is None:
            self._stop_reason = reason

    def _on_signal(self, signum, _frame) -> None:
        self.interrupts += 1
        name = signal.Signals(signum).name
        if self.interrupts == 1:
            text = f"!!! {name}: stopping; every daemon finishes its file (up to 15 s)"
        else:
            text = f"!!! {name} again: already stopping, finishing the files (no data is lost)"
        self.request_stop("signal")
        try:  # a signal handler must not re-enter a buffered print
            os.write(self.out.fileno(), f"\n{text}\n".encode())
        except (OSError, ValueError, AttributeError):
            pass

    def run(self) -> int:
        """Record; 0 when the recording ended normally, else non-zero with :attr:`failure` set."""
        from dbtools.provenance import versions

        try:
            lock = SessionLock(self.session)
        except OSError:
            self.failure = f"{self.session}: another process is recording into this session"
            self.failure_code = 2
            return self.failure_code
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.status_dir.mkdir(parents=True, exist_ok=True)
            self.log_dir.mkdir(exist_ok=True)
            self._make_reserve()
            self.manifest = {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "handdb_version": versions()["handdb"],
                "versions": versions("mcap", "depthai"),
                "created_unix_ns": time.time_ns(),
                "t0_ns": self.t0_ns,
                "end_ns": self.end_ns,
                "config": self.config,
                "supervisor_file": SUPERVISOR_FILE,
                "prompts": [p.__dict__ for p in self.prompts],
            }
            if self.ground_truth:
                self.manifest["ground_truth"] = self.ground_truth
            try:
                write_atomic(
                    self.session / "config.json", json.dumps(self.config, indent=1, sort_keys=True)
                )
                meta = {"rig": {"config_json": json.dumps(self.config)}}
                self.writer = McapDeviceWriter(self.session / SUPERVISOR_FILE, "supervisor", meta)
            except OSError as e:
                self._release_reserve()
                self.failure = f"{self.session}: cannot start the recording: {e.strerror or e}"
                self.failure_code = 5 if is_disk_full(e) else 2
                return self.failure_code
            self._write_manifest("starting")
            try:
                for d in self.daemons:
                    if self._stop_reason is None:
                        self._start(d)
                if self._stop_reason is None and self._wait_ready() and self._check_started():
                    self._go()
                    self._loop()
            except OSError as e:
                if not is_disk_full(e):
                    raise
                self._on_disk_full(str(e.strerror or e))
            finally:
                self._shutdown()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self._release_reserve()
            lock.release()
        return self._outcome()

    @property
    def started(self) -> bool:
        """True once the devices were told to go (some data may have been recorded)."""
        return self.t0_ns is not None

    def _outcome(self) -> int:
        if self.failure is not None:
            return self.failure_code or 1
        if self.disk_full:
            devices = self.manifest.get("devices", {})
            unfinished = [
                f
                for d in self.daemons
                for f, i in devices.get(d.name, {}).get("file_info", {}).items()
                if not i.get("finished")
            ]
            t = (time.monotonic_ns() - self.t0_ns) / 1e9 if self.t0_ns else 0.0
            left = (
                f"; unfinished: {', '.join(unfinished) or 'manifest.json'} "
                f"(run `handdb recover {self.session}` once there is space)"
                if unfinished or self._manifest_error
                else "; every file was finished"
            )
            self.failure = f"disk full: recording stopped after {max(t, 0.0):.1f} s{left}"
            self.failure_code = 5
            return 5
        if self._stop_reason == "signal" and not self.started:
            self.failure = "interrupted during start-up: nothing was recorded"
            self.failure_code = 130
            return 130
        bad = [d for d in self.daemons if d.state == "failed"]
        if bad:
            self.failure = "; ".join(
                f"{d.name} daemon failed: {d.reason or 'see logs/' + d.name + '.log'}" for d in bad
            )
            self.failure_code = 1
            return 1
        return 0

    def _check_started(self) -> bool:
        """Every device must have started (else abort), unless missing devices are allowed."""
        dead = [d for d in self.daemons if d.proc is not None and d.proc.poll() is not None]
        slow = [
            d
            for d in self.daemons
            if d.proc is not None
            and d.proc.poll() is None
            and self._status(d.name).get("state") != "ready"
        ]
        problems = []
        for d in dead:
            code = d.proc.returncode
            d.exit_codes.append(code)
            d.proc = None
            d.state = "failed"
            d.reason = self._death_reason(d, code)
            if code == 5:
                self._on_disk_full(f"{d.name} daemon: {d.reason}")
            problems.append(f"{d.name} did not start: {d.reason}")
        for d in slow:
            problems.append(f"{d.name} did not get ready within the start-up timeout")
        if not problems or self._stop_reason is not None:
            return self._stop_reason is None
        if not self.allow_missing or len(dead) + len(slow) == len(self.daemons):
            self.failure = "; ".join(problems)
            self.failure_code = 4
            self._event("start_failed", self.failure)
            self.request_stop("a device did not start")
            return False
        for d in dead:
            d.restart, d.state = False, "missing"
        for line in problems:
            self._say(f"!!! {line}; recording the others (--allow-missing-device)")
            self._event("device_missing", line)
        return True

    def _wait_ready(self, timeout_s: float = 90.0) -> bool:
        """Wait until every daemon has opened its device (or died); False if stopped meanwhile."""
        deadline = time.monotonic() + timeout_s
        while self._stop_reason is None and time.monotonic() < deadline:
            waiting = [
                d
                for d in self.daemons
                if d.proc is not None
                and d.proc.poll() is None
                and self._status(d.name).get("state") != "ready"
            ]
            if not waiting:
                return True
            time.sleep(0.02)
        return self._stop_reason is None

    def _go(self) -> None:
        self.t0_ns = time.monotonic_ns() + 300_000_000
        self.end_ns = None if self.duration_s is None else self.t0_ns + int(self.duration_s * 1e9)
        go = self.status_dir / "go.json"
        tmp = go.with_suffix(".tmp")
        tmp.write_text(json.dumps({"t0_ns": self.t0_ns, "end_ns": self.end_ns}))
        os.replace(tmp, go)
        self.manifest.update(t0_ns=self.t0_ns, end_ns=self.end_ns)
        if self.ground_truth:
            self.ground_truth["t0_ns"] = self.t0_ns
            self.manifest["ground_truth"] = self.ground_truth
            self.writer.add_metadata("ground_truth", {"json": json.dumps(self.ground_truth)})
        self._event("start", "recording started", t0_ns=self.t0_ns, end_ns=self.end_ns)
        self._write_manifest("recording")

    def _prompt(self, p: Prompt, shown: bool = True) -> None:
        if shown:
            self._say(f">>> {p.text}")
        self._event(
            "prompt",
            p.text,
            label=p.label,
            # t_start..t_end is the span the label applies to (the pose held); t_shown_s is
            # when the instruction appeared, a transition earlier
            t_shown_s=p.t_s,
            t_start_s=p.t_label_s,
            t_end_s=p.t_end_s,
            t_start_ns=self.t0_ns + int(p.t_label_s * 1e9),
            t_end_ns=self.t0_ns + int(p.t_end_s * 1e9),
            shown=shown,
        )

    def _loop(self) -> None:
        next_prompt, last_manifest, last_line = 0, time.monotonic(), 0.0
        while self._stop_reason is None:
            now_ns = time.monotonic_ns()
            t_rel = (now_ns - self.t0_ns) / 1e9
            while next_prompt < len(self.prompts) and self.prompts[next_prompt].t_s <= t_rel:
                self._prompt(self.prompts[next_prompt])
                next_prompt += 1
            self._check_daemons()
            if self.end_ns is not None and now_ns >= self.end_ns:
                if all(d.proc is None or d.proc.poll() is not None for d in self.daemons):
                    self.request_stop("duration reached")
                elif now_ns >= self.end_ns + 15e9 and not any(
                    d.self_terminating and d.proc is not None and d.proc.poll() is None
                    for d in self.daemons
                ):
                    self.request_stop("duration reached (daemons did not stop by themselves)")
            elif all(d.state in ("finished", "failed") for d in self.daemons):
                self.request_stop("every daemon ended")
            self._check_disk()
            mono = time.monotonic()
            if mono - last_line >= 0.5:
                self._status_line(t_rel)
                last_line = mono
            if mono - last_manifest >= 2.0:
                self._write_manifest("recording")
                last_manifest = mono
            time.sleep(0.05)
        if self.end_ns is not None and self._stop_reason == "every daemon ended":
            # faster than real time (simulated --fast): the devices covered the whole scripted
            # timeline before the clock reached its later prompts; log them, marked not shown
            for p in self.prompts[next_prompt:]:
                if self.t0_ns + p.t_s * 1e9 < self.end_ns:
                    self._prompt(p, shown=False)

    def _check_daemons(self) -> None:
        for d in self.daemons:
            if d.proc is None:
                if d.state == "died" and time.monotonic() >= d.next_restart:
                    d.restarts += 1
                    self._event(
                        "restart",
                        f"restarting {d.name} daemon (attempt {d.restarts})",
                        device=d.name,
                    )
                    self._start(d)
                continue
            code = d.proc.poll()
            if code is None:
                continue
            d.exit_codes.append(code)
            d.proc = None
            ending = self.end_ns is not None and time.monotonic_ns() >= self.end_ns - 2e8
            if code == 0:
                d.state = "finished"
                self._event("daemon_exit", f"{d.name} daemon finished", device=d.name, code=code)
                continue
            d.reason = self._death_reason(d, code)
            self._say(f"!!! {d.name} daemon died (exit {code}): {d.reason}")
            self._event(
                "daemon_died",
                f"{d.name} daemon died (exit {code}): {d.reason}",
                device=d.name,
                code=code,
            )
            if code == 5 or (self._disk_free() < self.disk_stop):
                self._on_disk_full(f"{d.name} daemon: {d.reason}")
                d.state = "failed"
            elif d.restart and not ending and d.restarts < self.max_restarts:
                d.state = "died"
                d.next_restart = time.monotonic() + min(2.0 * (d.restarts + 1), 10.0)
            else:
                d.state = "failed"

    def _disk_free(self) -> int:
        try:
            return shutil.disk_usage(self.session).free
        except OSError:
            return 0

    def _check_disk(self) -> None:
        free = self._disk_free()
        if free < self.disk_stop:
            self._on_disk_full(f"disk almost full, {free / 1e6:.1f} MB free")
        elif free < self.disk_warn and not self._warned_disk:
            self._warned_disk = True
            self._say(f"!!! warning: only {free / 1e9:.1f} GB free on {self.session}")
            self._event("disk_warning", f"{free} bytes free", free_bytes=free)

    def _status_line(self, t_rel: float) -> None:
        parts = [f"t={t_rel:6.1f}s"]
        total = 0
        for d in self.daemons:
            s = self._status(d.name)
            total += s.get("bytes", 0)
            rate = s.get("fps", s.get("rate_hz", 0.0))
            parts.append(
                f"{d.name}[{d.state}] {rate:5.1f}/s drops {s.get('drops', 0)} q {s.get('queue', 0)}"
            )
        elapsed = max(t_rel, 1e-3)
        free = self._disk_free()
        parts.append(f"{total / 1e6 / elapsed:5.1f} MB/s  free {free / 1e9:.1f} GB")
        if self.out.isatty():
            print("\r\033[K" + " | ".join(parts), end="", file=self.out, flush=True)
        elif time.monotonic() - getattr(self, "_last_plain", 0.0) >= 5.0:  # logs: a line every 5 s
            self._last_plain = time.monotonic()
            print(" | ".join(parts), file=self.out, flush=True)

    def _shutdown(self) -> None:
        for d in self.daemons:
            if d.proc is not None and d.proc.poll() is None:
                d.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 15.0
        for d in self.daemons:
            if d.proc is None:
                continue
            try:
                code = d.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                d.proc.kill()
                code = d.proc.wait()
                self._event(
                    "daemon_killed", f"{d.name} did not stop in 15 s; killed", device=d.name
                )
            d.exit_codes.append(code)
            d.state = "finished" if code == 0 else "failed"
            if code != 0:
                d.reason = self._death_reason(d, code)
                if code == 5:
                    self._on_disk_full(f"{d.name} daemon: {d.reason}")
            d.proc = None
        self._event("stop", f"recording stopped: {self._stop_reason}", reason=self._stop_reason)
        print("", file=self.out)
        try:
            self.writer.close()
        except OSError as e:
            if is_disk_full(e):
                self._on_disk_full(f"could not finish {SUPERVISOR_FILE}")
            self._say(f"!!! could not finish {SUPERVISOR_FILE}: {e}")
        self._write_manifest("finished", final=True)
