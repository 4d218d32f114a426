"""``handdb demo``: the whole flow on the simulated rig (or, with ``--real``, on the ASL crops).

Simulated: record a training and a test session (simulated camera + the CyberGlove
emulator on a pty with an injected transport latency and clock drift, each session
starting and ending with fist / open hand / fist), sync and annotate both, build a database with
low-dispersion sampling from the training session, run SIG and SRC classification of the
held postures (the database: a fixed number of held frames per posture of the training
session), SIG pose regression and the robustness suite on the test session, and write one
report folder (``report.md`` + a self-contained ``report.html``).

Real: import the ASL crops from ``../shared/data``, split them contiguously per
letter, and run the same benchmarks.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dbtools.errors import DataError, UserError

XU_PROTOCOL = (
    Path(__file__).resolve().parent.parent / "capture" / "protocols" / "xu_eight_postures.toml"
)
PERTURB = "rotate:0-90,scale:0.8-1.2,noise:4,occlude:0.2"
SESSIONS = (("train", 1, 120.0), ("test", 2, 80.0))  # name, seed, injected glove latency (ms)


class Steps:
    """Numbered progress lines with the time each step took."""

    def __init__(self, total: int) -> None:
        self.total, self.n, self.t0 = total, 0, time.perf_counter()
        self._t = self.t0

    def start(self, text: str) -> None:
        self.n += 1
        self._t = time.perf_counter()
        print(f"[{self.n}/{self.total}] {text}", flush=True)

    def done(self, text: str) -> None:
        print(f"      {text} ({time.perf_counter() - self._t:.0f} s)", flush=True)


def _rig(path: Path, seed: int, latency_ms: float) -> Path:
    path.write_text(f"""# simulated rig of the demo
[camera]
source = "sim"
fps = 30
width = 320
height = 240
color_format = "jpeg"
[glove]
kind = "sim"
rate_hz = 100
[sim]
realtime = false
seed = {seed}
glove_drift_ppm = 40.0
glove_latency_ms = {latency_ms}
hand = "random"
depth_noise = "stereo"
""")
    return path


def record_sessions(out: Path) -> dict[str, Path]:
    """Record the train and test sessions at once (two supervisors, each with its daemons)."""
    procs = {}
    for name, seed, latency in SESSIONS:
        rig = _rig(out / f"rig_{name}.toml", seed, latency)
        log = open(out / f"record_{name}.log", "w")
        cmd = [
            sys.executable,
            "-m",
            "handdb",
            "record",
            str(out / "sessions" / name),
            "--config",
            str(rig),
            "--protocol",
            str(XU_PROTOCOL),
            "--fast",
            "--seed",
            str(seed),
        ]
        procs[name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log)
    for name, (p, log) in procs.items():
        code = p.wait()
        log.close()
        if code != 0:
            tail = (out / f"record_{name}.log").read_text().strip().splitlines()[-1:]
            raise DataError(
                f"recording the {name} session failed (exit {code}): {' '.join(tail)} "
                f"(log: {out / f'record_{name}.log'})"
            )
    return {name: out / "sessions" / name for name, _, _ in SESSIONS}


def session_contact_sheet(session: Path, out: Path, n: int = 12) -> Path:
    """Colour and depth of ``n`` evenly spread frames of a recorded session, labelled by protocol step."""
    import cv2

    from capture.session import SessionReader
    from dbtools.viz import contact_sheet, depth_to_bgr

    reader = SessionReader(session)
    total = len(reader.frame_times())
    want = set(np.linspace(0, max(total - 1, 0), n).round().astype(int).tolist())
    tiles, labels = [], []
    for i, f in enumerate(reader.frames()):
        if i in want:
            truth = getattr(f, "truth", None) or {}
            tiles += [f.color, depth_to_bgr(f.depth, 300, 2400)]
            labels += [f"{i / 30:5.1f}s {truth.get('label', '')}", "depth"]
    cv2.imwrite(str(out), contact_sheet(tiles, labels, cols=4, tile_width=240))
    return out


def sync_all(sessions: dict[str, Path]) -> dict[str, dict]:
    """Sync each session; compare the fitted offset with the injected latency (the truth)."""
    from capture.session import SessionReader
    from sync.session_io import sync_session

    res = {}
    for name, path in sessions.items():
        s = sync_session(path)
        clock = SessionReader(path).ground_truth().glove_clock
        latency = float(clock.get("emulator_latency_ms", "nan"))
        # the driver's device-clock mapping removes the emulator's clock offset and drift;
        # a fixed transport latency is invisible to it, so the glove runs late by exactly that
        s["truth_offset_ms"] = -latency
        s["error_ms"] = s["offset_ms"] - s["truth_offset_ms"]
        res[name] = s
    return res


def _fmt(x, spec: str) -> str:
    return "n/a" if x is None else format(x, spec)


def _tips_vs_truth(s: dict) -> str:
    """'median / p95 / max' of sync's glove-only fingertip error against the truth, if reported."""
    ft = (s.get("truth_error") or {}).get("fingertip_mm")
    return "n/a" if not ft else f"{ft['median']:.2f} / {ft['p95']:.2f} / {ft['max']:.2f}"


def annotate_all(out: Path, sessions: dict[str, Path]) -> dict[str, dict]:
    """``handdb annotate`` on every session at once; joint error of the fits against the truth."""
    from dbtools.annotate import table as AT
    from handdb.commands.annotate import TRUTH_FILE

    procs = {}
    for name, path in sessions.items():
        log = open(out / f"annotate_{name}.log", "w")
        cmd = [sys.executable, "-m", "handdb", "annotate", str(path), "--preview", "6"]
        procs[name] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log)
    res = {}
    for name, (p, log) in procs.items():
        code = p.wait()
        log.close()
        if code != 0:
            raise DataError(
                f"annotating the {name} session failed (exit {code}); log: {out / f'annotate_{name}.log'}"
            )
        table, _meta = AT.read_annotations(sessions[name] / AT.FILENAME)
        good = AT.usable(table)
        # annotate's own end-to-end report against the truth (the subject's true hand)
        truth = json.loads((sessions[name] / TRUTH_FILE).read_text())
        u = truth.get("usable", {})
        glove = truth.get("glove_only", {}).get("fingertips", {})
        res[name] = {
            "frames": len(table),
            "usable": len(good),
            "flagged": len(table) - len(good),
            "joint_mm_mean": u.get("joints", {}).get("mean_mm") or float("nan"),
            "joint_mm_p95": u.get("joints", {}).get("p95_mm") or float("nan"),
            "tip_mm_median": u.get("fingertips", {}).get("median_mm") or float("nan"),
            "tip_mm_p95": u.get("fingertips", {}).get("p95_mm") or float("nan"),
            "glove_tip_mm_median": glove.get("median_mm") or float("nan"),
            "glove_tip_mm_p95": glove.get("p95_mm") or float("nan"),
        }
    return res


def build_databases(out: Path, sessions: dict[str, Path], epsilon_deg: float, max_n: int) -> dict:
    from dbtools.build import build_database
    from handdb.commands.build import session_frames

    train = build_database(
        out / "db" / "train",
        [sessions["train"]],
        session_frames,
        epsilon=epsilon_deg,
        max_samples=max_n,
    )
    test = build_database(out / "db" / "test", [sessions["test"]], session_frames, epsilon=0.0)
    # every usable training frame, for the classification database: the low-dispersion sample
    # keeps one frame per point of pose space, so a posture held still for two seconds (one
    # point) gives it only a few frames, while the transitions between postures fill Λ
    frames = build_database(
        out / "db" / "train_frames", [sessions["train"]], session_frames, epsilon=0.0
    )
    return {"train": train, "test": test, "train_frames": frames}


def per_label(db, labels, k: int):
    """``k`` samples of each label, evenly spread in time over its frames (every hold of it)."""
    order = np.argsort(db.table["time_ns"].to_numpy(), kind="stable")
    lab = np.asarray(db.labels, dtype=object)[order]
    idx: list[int] = []
    for name in labels:
        i = order[lab == name]
        if len(i):
            idx += i[
                np.unique(np.linspace(0, len(i) - 1, min(k, len(i))).round().astype(int))
            ].tolist()
    return db.take(sorted(idx))


def label_check(db, session: Path) -> tuple[int, int]:
    """(samples whose simulated truth is their label, samples): are the labels held poses?"""
    from capture.session import SessionReader

    gt = SessionReader(session).ground_truth()
    truth = dict(zip(gt.frame_seq.tolist(), gt.labels.tolist(), strict=True))
    hits = n = 0
    for src, lab in zip(db.sources, db.labels, strict=True):
        seq = int(str(src).rsplit("#seq", 1)[1])
        hits += truth.get(seq) == lab
        n += 1
    return hits, n


def _bench(train, test, methods, task, out: Path, ex, perturb=None) -> dict:
    from recognizers.harness import parallel_executor, run_benchmark
    from recognizers.perturb import parse_perturb

    return run_benchmark(
        train,
        test,
        methods,
        task,
        out,
        executor=parallel_executor(ex),
        perturbations=parse_perturb(perturb) if perturb else None,
        log=lambda s: print(f"      {s}", flush=True),
    )


def _limit(db, n: int):
    return db if len(db) <= n else db.take(np.linspace(0, len(db) - 1, n).round().astype(int))


def _method_rows(results: dict, key: str) -> list[list[str]]:
    rows = []
    for name in results["_run"]["methods"]:
        r = results.get(name, {})
        if "fit_error" in r:
            rows.append([name, f"fit failed: {r['fit_error']}"] + [""] * 3)
            continue
        q = r["timings"]["query"]
        if key == "accuracy":
            val = f"{100 * r['accuracy']:.1f}%"
            extra = f"{r['errors']['count']} / {r['n_queries']}"
        else:
            tip = r.get("fingertip_mm", {})
            b5 = r.get("fingertip_best_of_5_mm", {})
            val = f"{tip.get('median', float('nan')):.1f}"
            extra = f"{b5.get('median', float('nan')):.1f}" if b5.get("n") else "–"
        rows.append(
            [
                name,
                val,
                extra,
                f"{q.get('median_ms', float('nan')):.2f}",
                f"{q.get('p95_ms', float('nan')):.2f}",
            ]
        )
    return rows


def _bench_section(
    rep, title: str, results: dict, folder: Path, key: str, confusion: bool = True, note: str = ""
) -> None:
    from recognizers.robustness import robustness_rows

    rep.heading(title)
    if note:
        rep.paragraph(note)
    head = (
        ["method", "accuracy", "frame errors", "query ms (median)", "query ms (p95)"]
        if key == "accuracy"
        else [
            "method",
            "fingertip mm (median)",
            "best of 5 (median)",
            "query ms (median)",
            "query ms (p95)",
        ]
    )
    rep.table(head, _method_rows(results, key))
    for name in results["_run"]["methods"]:
        png = results.get(name, {}).get("confusion_png")
        if png and confusion:
            rep.image(folder / png, f"confusion matrix: {name}")
    if results["_run"].get("fingertip_png"):
        rep.image(
            folder / results["_run"]["fingertip_png"],
            "fingertip error per query (like the SIG paper's Fig. 4)",
        )
    head, rows = robustness_rows(results)
    if rows:
        rep.heading("Robustness: accuracy on perturbed test frames", 3)
        rep.table(head, rows)
        if results["_run"].get("robustness_png"):
            rep.image(
                folder / results["_run"]["robustness_png"], "accuracy against perturbation level"
            )


def run_sim(out: Path, workers: int, scheduler: str | None, quick: bool) -> list[str]:
    from dbtools.coverage import coverage, plot_coverage
    from dbtools.database import Database
    from dbtools.executor import make_executor
    from dbtools.refposes import XU_POSTURES
    from dbtools.report import Report

    steps = Steps(7)
    steps.start(
        "recording a training and a test session in parallel: simulated camera 320x240 @ 30 fps + "
        "CyberGlove emulator on a pty (real serial driver), glove latency 120 / 80 ms, drift 40 ppm, "
        "Xu et al.'s eight postures between fist-open-fist gestures"
    )
    sessions = record_sessions(out)
    sheet = session_contact_sheet(sessions["train"], out / "sessions" / "contact_sheet.png")
    steps.done(f"sessions in {out / 'sessions'}; frames to look at: {sheet}")

    steps.start(
        "sync: fist-open-fist found in glove angles and depth silhouettes, clock fitted, glove resampled"
    )
    syncs = sync_all(sessions)
    for name, s in syncs.items():
        print(
            f"      {name}: offset {s['offset_ms']:.2f} ms (truth {s['truth_offset_ms']:.2f}), drift "
            f"{s['drift_ppm']:.1f} ppm, confidence {s['confidence']:.2f}, {s['frames']} frames"
        )
    steps.done("aligned.parquet, sync.json, sync.png in each session")

    steps.start(
        "annotate: the glove-posed hand model fitted to every depth frame (ICP), wrist pose in camera coordinates"
    )
    anns = annotate_all(out, sessions)
    for name, a in anns.items():
        print(
            f"      {name}: {a['usable']} of {a['frames']} frames fitted, joint error vs truth mean "
            f"{a['joint_mm_mean']:.1f} mm, p95 {a['joint_mm_p95']:.1f} mm"
        )
    steps.done("annotations.parquet and annotate_preview/ in each session")

    steps.start(
        "build: low-dispersion sampling of the training session (SIG paper, section 4); test "
        "database; every training frame (for the classification database)"
    )
    builds = build_databases(out, sessions, epsilon_deg=0.5, max_n=200 if quick else 400)
    tr_rep = builds["train"]
    train_db, test_db = Database.open(out / "db" / "train"), Database.open(out / "db" / "test")
    s = tr_rep.sampling
    print(
        f"      train: |Ω| {s['n_omega']} -> |Λ| {s['n_lambda']}, dispersion {s['dispersion']:.2f} deg; "
        f"test: {len(test_db)} frames"
    )
    from dbtools.build import collect_omega

    _, omega_poses, _, _ = collect_omega([sessions["train"]])
    omega, lam = omega_poses[:, 6:], train_db.poses[:, 6:]
    cover = coverage(omega, lam)
    plot_coverage(omega, lam, out / "db" / "coverage.png", "training database coverage")
    steps.done(f"covering radius {cover.max():.2f} deg, median {np.median(cover):.2f} deg")

    n_q = 150 if quick else 400
    per_posture = 16 if quick else 25
    # classification: held postures only (the protocol labels no transition frames); the
    # database is a fixed number of held frames per posture of the training session
    posture_train = per_label(
        Database.open(out / "db" / "train_frames").filter(label=list(XU_POSTURES)),
        XU_POSTURES,
        per_posture,
    )
    posture_test = _limit(test_db.filter(label=list(XU_POSTURES)), n_q)
    checks = {
        "train": label_check(posture_train, sessions["train"]),
        "test": label_check(posture_test, sessions["test"]),
    }
    with make_executor(workers, scheduler) as ex:
        steps.start(
            f"classification on the test session ({len(posture_test)} frames of held postures, "
            f"{len(posture_train)} held frames of the training session, {per_posture} per posture; "
            f"labels true to the simulator: "
            + ", ".join(f"{n} {h}/{m}" for n, (h, m) in checks.items())
            + "): SIG, SIG-depth, SRC, SRC-Fourier, thumb-nn"
        )
        cls = _bench(
            posture_train,
            posture_test,
            ["sig", "sig-depth", "src", "src-fourier", "thumb-nn"],
            "classify",
            out / "bench_classify",
            ex,
        )
        steps.done(f"report in {out / 'bench_classify'}")
        steps.start(
            "pose regression on the test session: SIG1 / SIG5, SIG-depth, the NN bound, thumb-nn"
        )
        reg = _bench(
            train_db,
            _limit(test_db, n_q),
            ["sig", "sig-depth", "nn-pose", "thumb-nn"],
            "regress",
            out / "bench_regress",
            ex,
        )
        steps.done(f"report in {out / 'bench_regress'}")
        steps.start(f"robustness: {PERTURB} on the test postures (SIG, SRC, thumb-nn)")
        rob = _bench(
            posture_train,
            _limit(posture_test, 60 if quick else 120),
            ["sig", "src", "thumb-nn"],
            "classify",
            out / "bench_robust",
            ex,
            PERTURB,
        )
        steps.done(f"report in {out / 'bench_robust'}")

    rep = Report("handdb demo: the simulated rig, end to end")
    rep.paragraph(
        f"Two sessions recorded with the simulated camera (320x240 depth + colour at 30 fps) and the "
        f"CyberGlove emulator driven through its real serial driver over a pseudo-terminal. "
        f"Protocol: {XU_PROTOCOL.name}. Total time {time.perf_counter() - steps.t0:.0f} s."
    )
    rep.image(sheet, "frames of the training session (colour and depth), with the protocol step")
    rep.heading("Sync")
    rep.table(
        [
            "session",
            "fitted offset ms",
            "truth ms",
            "error ms",
            "drift ppm",
            "drift from",
            "mapping sigma max ms",
            "confidence",
            "frames",
            "glove vs truth: fingertips median / p95 / max mm",
        ],
        [
            [
                n,
                f"{s['offset_ms']:.2f}",
                f"{s['truth_offset_ms']:.2f}",
                f"{s['error_ms']:+.2f}",
                f"{s['drift_ppm']:.1f}",
                s["drift_source"],
                _fmt((s.get("mapping_uncertainty") or {}).get("max_ms"), ".2f"),
                f"{s['confidence']:.2f}",
                s["frames"],
                _tips_vs_truth(s),
            ]
            for n, s in syncs.items()
        ],
    )
    rep.paragraph(
        "The last column is sync's end-to-end check (sync_truth_error.json in each session): the "
        "aligned glove angles posed on the true wrist, against the simulator's true hand, per "
        "frame; it is computed after the fit and never used by it."
    )
    for n, p in sessions.items():
        rep.image(
            p / "sync.png", f"{n} session: openness of glove and camera, before and after alignment"
        )
    rep.heading("Annotation")
    rep.paragraph(
        "Each frame's wrist pose fitted by ICP of the glove-posed model to the depth point cloud; "
        "joint positions in camera coordinates compared with the simulator's true pose. The "
        "simulated subject's hand differs from the model (bone lengths, finger radii, palm width, "
        "surface) and the depth has stereo errors; annotate calibrates the hand from the open-hand "
        "frames. Fingertips: glove only (the aligned glove angles on the true wrist) beside the "
        "annotation (annotate_truth.json)."
    )
    rep.table(
        [
            "session",
            "frames",
            "fitted (usable)",
            "flagged",
            "joint error mean mm",
            "p95 mm",
            "fingertip glove only median / p95 mm",
            "fingertip annotated median / p95 mm",
        ],
        [
            [
                n,
                a["frames"],
                a["usable"],
                a["flagged"],
                f"{a['joint_mm_mean']:.2f}",
                f"{a['joint_mm_p95']:.2f}",
                f"{a['glove_tip_mm_median']:.2f} / {a['glove_tip_mm_p95']:.2f}",
                f"{a['tip_mm_median']:.2f} / {a['tip_mm_p95']:.2f}",
            ]
            for n, a in anns.items()
        ],
    )
    for n, p in sessions.items():
        rep.image(p / "annotate_preview" / "worst.png", f"{n} session: the worst-fitting frames")
    rep.heading("Database coverage")
    rep.paragraph(
        f"|Ω| = {s_omega(tr_rep)} usable frames of the training session -> |Λ| = {s['n_lambda']} "
        f"samples (ε = {s['epsilon']} deg, max {s['max_samples']}); achieved dispersion "
        f"{s['dispersion']:.2f} deg; every frame of Ω lies within {cover.max():.2f} deg (eq. 1) of a "
        f"database sample (median {np.median(cover):.2f}). Excluded: "
        + (", ".join(f"{k} {v}" for k, v in tr_rep.excluded.items()) or "none")
        + "."
    )
    rep.image(
        out / "db" / "coverage.png",
        "Ω and Λ in pose space; distance of each frame to its nearest sample",
    )
    _bench_section(
        rep,
        "Classification (test session, Xu et al.'s eight postures)",
        cls,
        out / "bench_classify",
        "accuracy",
        note=(
            f"Queries: {len(posture_test)} frames of the test session while a posture is held, "
            f"evenly spread; the protocol labels a posture's hold only, so the frames on the way "
            f"from one posture to the next are neither queried nor in the database. Database: "
            f"{len(posture_train)} held frames of the training session, {per_posture} per posture "
            f"spread over both of its holds (not the low-dispersion sample: a held posture is "
            f"one point of pose space there, and the transitions fill it). The two sessions are "
            f"two simulated subjects (different hands), so this is person-independent with one "
            f"training subject. Labels checked against the simulator's truth: "
            + ", ".join(f"{n} {h} of {m} held as labelled" for n, (h, m) in checks.items())
            + "."
        ),
    )
    _bench_section(rep, "Pose regression (test session)", reg, out / "bench_regress", "regress")
    _bench_section(rep, "Robustness", rob, out / "bench_robust", "accuracy", confusion=False)
    md, page = rep.write(out / "report")

    acc = ", ".join(
        f"{n} {100 * cls[n]['accuracy']:.1f}%"
        for n in cls["_run"]["methods"]
        if "accuracy" in cls.get(n, {})
    )
    tips = ", ".join(
        f"{n} {reg[n]['fingertip_mm']['median']:.1f} mm"
        for n in reg["_run"]["methods"]
        if reg.get(n, {}).get("fingertip_mm", {}).get("n")
    )
    b5 = reg.get("sig", {}).get("fingertip_best_of_5_mm", {})
    tq = ", ".join(
        f"{n} {cls[n]['timings']['query']['median_ms']:.2f} ms"
        for n in cls["_run"]["methods"]
        if cls.get(n, {}).get("timings", {}).get("query", {}).get("n")
    )
    return [
        str(page),
        str(md),
        "sync error vs ground truth: "
        + ", ".join(f"{n} {s['error_ms']:+.2f} ms" for n, s in syncs.items())
        + "; glove-only fingertip error median / p95 / max mm "
        + ", ".join(f"{n} {_tips_vs_truth(s)}" for n, s in syncs.items())
        + "; annotation joint error "
        + ", ".join(f"{n} {a['joint_mm_mean']:.1f} mm" for n, a in anns.items()),
        f"database: |Ω| {s_omega(tr_rep)} -> |Λ| {s['n_lambda']} (dispersion {s['dispersion']:.2f} deg)",
        f"accuracy on held postures ({len(posture_test)} queries, {len(posture_train)} held "
        f"training frames): {acc}",
        f"median fingertip error: {tips}"
        + (f"; SIG5 {b5['median']:.1f} mm" if b5.get("n") else ""),
        f"time per query (median): {tq}",
    ]


def s_omega(rep) -> int:
    return int(rep.sampling.get("n_omega", rep.omega))


def run_real(out: Path, workers: int, scheduler: str | None, quick: bool) -> list[str]:
    from dbtools.database import Database
    from dbtools.datapaths import shared_data_dir
    from dbtools.executor import make_executor
    from dbtools.importers.asl import import_asl
    from dbtools.report import Report
    from dbtools.split import split_database

    src = shared_data_dir() / "asl-fingerspelling-a"
    if not src.is_dir():
        raise UserError(
            f"{src}: the ASL crops are not there (set HANDDB_DATA to the shared data folder)"
        )
    steps = Steps(4)
    steps.start(f"importing the ASL finger-spelling crops from {src}")
    import_asl(src, out / "db" / "asl", max_per_label=160 if quick else None)
    steps.done(f"database {out / 'db' / 'asl'}")
    steps.start(
        "contiguous 2/3 | 1/3 split per letter (never at random: neighbouring frames are near duplicates)"
    )
    split_database(out / "db" / "asl", out / "db" / "train", out / "db" / "test", 2 / 3)
    train = Database.open(out / "db" / "train").filter(has_color=True)
    test = Database.open(out / "db" / "test").filter(has_color=True)
    steps.done(
        f"{len(train)} database samples, {len(test)} queries (frames with colour, so every method sees the same)"
    )
    methods = [
        "sig",
        "sig-exact",
        "sig-depth",
        "src",
        "src-bof",
        "src-fourier",
        "nn-joint",
        "ns-joint",
        "svm-bof",
        "svm-joint",
        "thumb-nn",
    ]
    with make_executor(workers, scheduler) as ex:
        steps.start(f"classification: {', '.join(methods)}")
        cls = _bench(train, test, methods, "classify", out / "bench_classify", ex)
        steps.done(f"report in {out / 'bench_classify'}")
        steps.start(f"robustness: {PERTURB} (SIG, SRC, thumb-nn)")
        rob = _bench(
            train,
            _limit(test, 80 if quick else 240),
            ["sig", "src", "thumb-nn"],
            "classify",
            out / "bench_robust",
            ex,
            PERTURB,
        )
        steps.done(f"report in {out / 'bench_robust'}")
    rep = Report("handdb demo --real: ASL finger-spelling crops (Pugeault & Bowden, user A)")
    rep.paragraph(
        f"Source {src}; {len(train)} database samples and {len(test)} queries with colour, contiguous "
        f"2/3 | 1/3 split per letter. Total time {time.perf_counter() - steps.t0:.0f} s."
    )
    _bench_section(rep, "Classification", cls, out / "bench_classify", "accuracy")
    _bench_section(rep, "Robustness", rob, out / "bench_robust", "accuracy", confusion=False)
    md, page = rep.write(out / "report")
    acc = ", ".join(
        f"{n} {100 * cls[n]['accuracy']:.1f}%" for n in methods if "accuracy" in cls.get(n, {})
    )
    tq = ", ".join(
        f"{n} {cls[n]['timings']['query']['median_ms']:.2f} ms"
        for n in ("sig", "src", "thumb-nn")
        if cls.get(n, {}).get("timings", {}).get("query", {}).get("n")
    )
    rot = {
        n: rob[n]["robustness"].get("rotate:90", {}).get("accuracy")
        for n in ("sig", "src", "thumb-nn")
        if "robustness" in rob.get(n, {})
    }
    return [
        str(page),
        str(md),
        f"data: {len(train)} database samples, {len(test)} queries, 24 letters",
        f"accuracy: {acc}",
        "accuracy at 90 deg in-plane rotation: "
        + ", ".join(f"{n} {100 * v:.1f}%" for n, v in rot.items() if v is not None),
        f"time per query (median): {tq}",
    ]


def run_demo(
    out: str | Path,
    real: bool = False,
    workers: int = 2,
    scheduler: str | None = None,
    quick: bool = False,
) -> int:
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise UserError(f"{out}: exists and is not empty; remove it or pass another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create output folder {out}: {e.strerror}") from None
    t0 = time.perf_counter()
    lines = (run_real if real else run_sim)(out, workers, scheduler, quick)
    page, md, *summary = lines
    (out / "summary.json").write_text(
        json.dumps(
            {"report": page, "summary": summary, "seconds": time.perf_counter() - t0}, indent=2
        )
    )
    print(f"\nreport: {page}  (markdown: {md})")
    for line in summary:
        print(f"  {line}")
    print(f"demo finished in {time.perf_counter() - t0:.0f} s: {out.resolve()}")
    return 0
