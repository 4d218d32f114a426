"""The benchmark harness: fit registered methods on one database, predict on another, score.

``run_benchmark`` writes into an output folder:
- ``results.json``: one key per method name (accuracy as a fraction, per-class numbers,
  fingertip/joint errors in mm, timings, parameters, frame-error counts) and ``_run``
  (databases, task, versions);
- ``report.md``: the comparison table and per-class numbers;
- ``confusion_<method>.png`` (classification) and ``fingertip_errors.png`` (regression, one
  box per method and per best-of-k variant, like the SIG paper's Fig. 4);
- ``predictions_<method>.csv``: one row per query.

The query loop is ``serial_executor``; any callable ``executor(recognizer, samples, desc)``
returning ``[(Prediction, seconds), ...]`` in sample order can replace it (e.g. a Dask one).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from dbtools.errors import UserError
from dbtools.review import without_rejected
from recognizers.base import FrameError, Prediction, make_method, release_frames
from recognizers.metrics import (
    classification_scores,
    confusion_matrix,
    regression_errors,
    timing_summary,
)

__all__ = ["predict_timed", "serial_executor", "parallel_executor", "run_benchmark", "Executor"]

Executor = Callable[..., list]


def predict_timed(rec, sample) -> tuple[Prediction, float]:
    """One query: (prediction, seconds of ``predict_one``). Any failure becomes
    ``Prediction(error=...)``. The depth frame is read from disk before the clock starts, so
    the time is the method's own (signature/feature extraction and matching)."""
    try:
        if getattr(sample, "has_depth", False):
            sample.depth_m  # noqa: B018 - cached read, outside the timing
    except UserError as e:
        return Prediction(error=f"data: {e}"), 0.0
    t0 = time.perf_counter()
    try:
        pred = rec.predict_one(sample)
    except FrameError as e:
        pred = Prediction(error=str(e) or "frame error")
    except UserError as e:  # unreadable frame file
        pred = Prediction(error=f"data: {e}")
    except Exception as e:  # noqa: BLE001 - a bug in one method must not end the run; it is reported
        pred = Prediction(error=f"unexpected {type(e).__name__}: {e}")
    dt = time.perf_counter() - t0
    release_frames(sample)
    return pred, dt


def serial_executor(
    rec, samples: Iterable, desc: str = "", total: int | None = None
) -> list[tuple[Prediction, float]]:
    """Predict every sample in order with a progress bar (shown on a terminal)."""
    from tqdm import tqdm

    return [
        predict_timed(rec, s)
        for s in tqdm(samples, total=total, desc=desc, unit="query", disable=None)
    ]


def parallel_executor(ex) -> Executor:
    """The query loop on a ``dbtools.executor.Executor`` (process pool or Dask): the fitted
    recognizer is sent to each worker once, the samples in chunks; results keep their order."""
    if getattr(ex, "workers", 1) <= 1 and type(ex).__name__ == "SerialExecutor":

        def serial(rec, samples: Iterable, desc: str = "", total: int | None = None):
            # the progress bar of the serial loop, counted on the executor like its maps
            c0, w0 = time.thread_time(), time.perf_counter()
            out = serial_executor(rec, samples, desc, total)
            if out:
                from dbtools.executor import count_serial

                count_serial(
                    ex, predict_timed, out, time.thread_time() - c0, time.perf_counter() - w0
                )
            return out

        serial.pool = ex  # the fit's per-frame maps and the figures count there too
        return serial

    def run(rec, samples: Iterable, desc: str = "", total: int | None = None):
        items = list(samples)
        return ex.map(predict_timed, items, shared=rec)

    run.pool = ex  # run_benchmark also hands it to each method's fit (per-frame features)
    return run


def _views_for(rec, train_db, test_db):
    """Train/test views holding only samples with the frames ``rec.requires``; counts dropped."""
    need = set(getattr(rec, "requires", ("depth",)))
    flags = {"has_depth": True} if "depth" in need else {}
    if "color" in need:
        flags["has_color"] = True
    if not flags:
        return train_db, test_db, 0
    tr, te = train_db.filter(**flags), test_db.filter(**flags)
    if "color" in need:  # colour not registered to depth (e.g. raw Kinect streams) is no colour
        tr, te = (v.take([]) if not _color_registered(v) else v for v in (tr, te))
    return tr, te, len(test_db) - len(te)


def _color_registered(db) -> bool:
    return (getattr(db, "manifest", None) or {}).get("params", {}).get("color_registered", True)


def _reason(msg: str) -> str:
    """Group error messages by their stem: the text before the first ':', numbers replaced by #."""
    import re

    stem = re.sub(r"\d+(\.\d+)?", "#", msg.split(":")[0].strip())
    return stem[:80] or "error"


def _versions() -> dict:
    from dbtools.provenance import versions

    return versions("numpy", "scipy", "numba", "opencv-python-headless", "scikit-learn")


def _stats(a: np.ndarray) -> dict:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"n": 0}
    return {
        "n": int(a.size),
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "std": float(a.std()),
    }


def _db_info(db) -> dict:
    return {
        "path": str(getattr(db, "root", "")),
        "n": len(db),
        "sources": list(getattr(db, "sources", []) or []),
    }


def run_benchmark(
    train_db,
    test_db,
    methods: Sequence[str],
    task: str,
    out: str | Path,
    *,
    executor: Executor | None = None,
    method_options: dict | None = None,
    best_of: int = 5,
    log: Callable[[str], None] = print,
    perturbations: Sequence | None = None,
) -> dict:
    """Fit each method on ``train_db``, predict ``test_db``, write the report folder.

    Parameters
    ----------
    train_db, test_db : dbtools.database.Database (or views)
    methods : method names or specs with options (``src:segment=nearest``,
        ``recognizers.base.parse_method_spec``); results are keyed by the spec as given
    task : "classify" or "regress"
    out : output folder (created)
    executor : replaces ``serial_executor`` for the query loop
    method_options : {name: {option: value}} passed to the method factories
    best_of : k of the best-of-k pose score (the paper's SIG5)
    perturbations : ``recognizers.perturb.parse_perturb(spec)``: score every method again on
        the test frames under each level (the robustness suite)

    Returns
    -------
    The results dict written to ``results.json``.
    """
    from recognizers.plots import plot_confusion, plot_error_boxes

    if task not in ("classify", "regress"):
        raise UserError(f"--task must be classify or regress, got {task!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    executor = executor or serial_executor
    method_options = method_options or {}
    # samples rejected in `handdb review` (the database folder's review.parquet) are left out
    train_db, n_rej_train = without_rejected(train_db)
    test_db, n_rej_test = without_rejected(test_db)
    if n_rej_train or n_rej_test:
        log(
            f"left out {n_rej_train} database and {n_rej_test} query samples rejected in review "
            "(review.parquet)"
        )
    all_test, all_train = test_db, train_db
    truth_labels = list(test_db.labels) if test_db.labels is not None else [None] * len(test_db)
    truth_poses = np.asarray(test_db.poses, np.float64)
    has_labels = any(t is not None for t in truth_labels)
    if task == "classify" and not has_labels:
        raise UserError(f"{getattr(test_db, 'root', 'test database')}: no labels to classify")
    if task == "regress" and not np.all(np.isfinite(truth_poses[:, 6:]), 1).any():
        raise UserError(
            f"{getattr(test_db, 'root', 'test database')}: no ground-truth poses to regress"
        )

    results: dict = {
        "_run": {
            "task": task,
            "train": _db_info(train_db),
            "test": _db_info(test_db),
            "methods": list(methods),
            "review_rejected": {"train": n_rej_train, "test": n_rej_test},
            "versions": _versions(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
    }
    tip_boxes: dict[str, np.ndarray] = {}
    figures = []  # confusion figures drawn on the executor's workers, beside the next method
    recs = []
    for name in methods:
        recs.append((name, make_method(name, **method_options.get(name, {}))))

    def one(name: str, rec, quiet: bool):
        """Fit and score one method: (result, error boxes, figure job, log lines)."""
        said: list[str] = []
        say = said.append if quiet else log
        tips: dict[str, np.ndarray] = {}
        figure = None
        rec.set_task(task)
        r: dict = {"method": name, "task": task}
        train_db, test_db, skipped = _views_for(rec, all_train, all_test)
        if skipped:
            r["queries_without_required_frames"] = skipped
            say(
                f"{name}: {skipped} of {len(all_test)} queries lack a {'/'.join(rec.requires)} frame and are left out"
            )
        test_ids = list(test_db.ids)
        truth_labels = list(test_db.labels) if test_db.labels is not None else [None] * len(test_db)
        truth_poses = np.asarray(test_db.poses, np.float64)
        train_pose = dict(zip(train_db.ids, np.asarray(train_db.poses, np.float64), strict=True))
        if not len(test_db) or not len(train_db):
            r["fit_error"] = (
                f"no samples with the {'/'.join(rec.requires)} frames this method needs"
            )
            say(f"{name}: {r['fit_error']}")
            return r, tips, None, said
        if getattr(executor, "pool", None) is not None:
            rec.use_executor(executor.pool)
        t0 = time.perf_counter()
        try:
            rec.fit(train_db)
        except FrameError as e:
            r["fit_error"] = str(e)
            say(f"{name}: fit failed: {e}")
            return r, tips, None, said
        r["fit_s"] = time.perf_counter() - t0
        pairs = executor(rec, iter(test_db), desc=name, total=len(test_db))
        preds = [p for p, _ in pairs]
        secs = [s for p, s in pairs if p.error is None]
        reasons = Counter(_reason(p.error) for p in preds if p.error is not None)
        r["n_queries"] = len(preds)
        r["errors"] = {"count": int(sum(reasons.values())), "reasons": dict(reasons)}
        r["timings"] = {"fit_s": r.pop("fit_s"), "query": timing_summary(secs)}
        if has_labels:
            pl = [p.label if p.error is None else None for p in preds]
            sc = classification_scores(truth_labels, pl)
            r.update(
                accuracy=sc["accuracy"],
                accuracy_answered=sc["accuracy_answered"],
                n_labelled=sc["n"],
                per_class=sc["per_class"],
            )
            cm, labels = confusion_matrix(truth_labels, pl)
            r["confusion"] = {"labels": labels, "matrix": cm.tolist()}
            if task == "classify":
                png = out / f"confusion_{name}.png"
                figure = _on_pool(executor, plot_confusion, cm, labels, png, name)
                r["confusion_png"] = png.name
        if task == "regress":
            pp = np.array(
                [
                    p.pose if (p.error is None and p.pose is not None) else np.full(27, np.nan)
                    for p in preds
                ],
                np.float64,
            )
            err = regression_errors(truth_poses, pp)
            r["fingertip_mm"] = _stats(err["fingertip_mm"])
            r["joint_mm"] = _stats(err["joint_mm"])
            if err["hand_frame"].any():  # glove-only poses: no wrist orientation to compare
                r["pose_errors_in_hand_frame"] = int(err["hand_frame"].sum())
            tips[name] = err["fingertip_mm"]
            best = _best_of(preds, truth_poses, train_pose, best_of)
            if best is not None:
                r[f"fingertip_best_of_{best_of}_mm"] = _stats(best)
                tips[f"{name} (best of {best_of})"] = best
            if has_labels:
                r["per_class_fingertip_mm"] = {
                    lab: _stats(err["fingertip_mm"][[t == lab for t in truth_labels]])
                    for lab in sorted({t for t in truth_labels if t is not None})
                }
        if perturbations:
            from recognizers.robustness import score_level

            r["robustness"] = {
                p.name: score_level(rec, test_db, p, executor, task, truth_labels, truth_poses)
                for p in perturbations
            }
        r["options"] = dict(getattr(rec, "options", None) or {})  # from the method spec
        r["params"] = rec.params()
        r["info"] = rec.info()
        _write_predictions(out / f"predictions_{name}.csv", test_ids, truth_labels, preds, pairs)
        say(_one_line(name, r))
        return r, tips, figure, said

    for name, r, tips, figure in _each_method(recs, one, executor, log):
        results[name] = r
        tip_boxes.update(tips)
        if figure is not None:
            figures.append(figure)
    if task == "regress" and tip_boxes:
        plot_error_boxes(tip_boxes, out / "fingertip_errors.png", title="fingertip error per query")
        results["_run"]["fingertip_png"] = "fingertip_errors.png"
    if perturbations:
        from recognizers.robustness import plot_robustness

        if plot_robustness(results, out / "robustness.png") is not None:
            results["_run"]["robustness_png"] = "robustness.png"
    results["_run"]["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    for job in figures:
        job.result()
    (out / "results.json").write_text(json.dumps(results, indent=2, default=_json_default))
    from recognizers.report import write_report

    write_report(results, out / "report.md")
    return results


def _each_method(recs, one, executor, log):
    """(name, result, boxes, figure) per method, in the given order.

    With a parallel executor, methods of different recognizer classes are fitted and scored
    side by side (one client thread per class; methods of one class run one after another,
    in order, because they share feature caches): while one method's client-side step runs
    (a codebook's k-means, an index build) the workers serve another method's frames.  Each
    method computes exactly what it would alone, so the answers are the serial ones; its log
    lines are printed in method order."""
    pool = getattr(executor, "pool", None)
    lanes: dict[type, list[int]] = {}
    for i, (_, rec) in enumerate(recs):
        lanes.setdefault(type(rec), []).append(i)
    if pool is None or getattr(pool, "in_process", False) or len(lanes) < 2:
        for name, rec in recs:
            r, tips, figure, _ = one(name, rec, False)
            yield name, r, tips, figure
        return
    from concurrent.futures import Future, ThreadPoolExecutor

    done = [Future() for _ in recs]

    def lane(members: list[int]) -> None:
        for k, i in enumerate(members):
            try:
                done[i].set_result(one(*recs[i], True))
            except BaseException as e:  # noqa: BLE001 - re-raised in the caller, in order
                done[i].set_exception(e)
                for j in members[k + 1 :]:
                    done[j].set_exception(
                        RuntimeError(f"{recs[j][0]}: not run, {recs[i][0]} failed")
                    )
                return

    with ThreadPoolExecutor(len(lanes), thread_name_prefix="bench-method") as threads:
        for members in lanes.values():
            threads.submit(lane, members)
        for (name, _), fut in zip(recs, done, strict=True):
            r, tips, figure, said = fut.result()
            for line in said:
                log(line)
            yield name, r, tips, figure


def _on_pool(executor, fn, *args):
    """``fn(*args)`` as a job on the executor's pool (``parallel_executor``), else here and now.
    The job's files are written by a worker: the output folder is on a file system the
    workers share, like the database folders they read frames from."""
    pool = getattr(executor, "pool", None)
    if pool is not None and hasattr(pool, "submit"):
        return pool.submit(fn, *args)
    from dbtools.executor import SerialExecutor

    return SerialExecutor().submit(fn, *args)


def _best_of(preds, truth_poses, train_pose, k) -> np.ndarray | None:
    if not any(len(p.neighbours) > 1 for p in preds if p.error is None):
        return None
    out = np.full(len(preds), np.nan)
    for i, p in enumerate(preds):
        if p.error is not None or not p.neighbours:
            continue
        cand = np.array([train_pose[n] for n in p.neighbours[:k] if n in train_pose])
        if not len(cand):
            continue
        e = regression_errors(np.repeat(truth_poses[i : i + 1], len(cand), 0), cand)["fingertip_mm"]
        if np.isfinite(e).any():
            out[i] = np.nanmin(e)
    return out


def _one_line(name: str, r: dict) -> str:
    parts = [name]
    if "accuracy" in r:
        parts.append(f"accuracy {r['accuracy']:.1%}")
    if "fingertip_mm" in r and r["fingertip_mm"].get("n"):
        parts.append(f"fingertip {r['fingertip_mm']['mean']:.1f} mm")
    q = r["timings"]["query"]
    if q.get("n"):
        parts.append(f"query {q['median_ms']:.2f} ms (p95 {q['p95_ms']:.2f})")
    parts.append(f"errors {r['errors']['count']}")
    return ", ".join(parts)


def _write_predictions(path: Path, ids, labels, preds, pairs) -> None:
    import csv

    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "label", "predicted", "error", "ms", "neighbours", "distances"])
        for i, (p, (_, s)) in enumerate(zip(preds, pairs, strict=True)):
            w.writerow(
                [
                    ids[i],
                    labels[i],
                    p.label,
                    p.error or "",
                    f"{s * 1e3:.3f}",
                    " ".join(p.neighbours),
                    " ".join(f"{d:.5g}" for d in p.distances),
                ]
            )


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
