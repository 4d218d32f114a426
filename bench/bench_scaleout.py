"""Speed-up of a bench run over the ASL database on 1 and 2 workers against the serial run.

Imports the ASL crops from ../shared/data (or $HANDDB_DATA) into a temporary folder, splits
them contiguously 2/3 | 1/3 per letter, and runs the same ``run_benchmark`` (SIG + SRC +
thumb-nn on the frames with colour: per-frame signatures and SRC features of the fit, the
queries and the confusion figures on the workers) serially, on a local process pool of 2 and
on local Dask clusters of 1 and 2 workers, which read the frames from the database folders
themselves.  Prints wall times, the speed-ups against the serial run and whether the
answers are identical.

Every process runs each library on one thread (``dbtools.executor.pin_threads``, here in the
main process too): the serial run is one core, and the client does not fight its workers.
The serial run is also repeated in a fresh process with the libraries' default threads
(BLAS, numba, OpenCV one per core; ``serial_default_threads``), to show what the
one-thread reference gives away.  Each backend first does a warm-up run on a separate small
database (worker start-up, imports, numba's cache, the database open; reported, not timed),
so the timed runs start equal.  On a parallel executor the harness runs methods of different
recognizer classes side by side (``recognizers.harness``), so the client's own steps (the
SRC codebook's k-means, index builds) overlap the workers' frames of the other methods.

Beside the wall time, for the machine this runs on (2 cores shared with other work):
- ``client_cpu_s``: CPU of this process; ``client_comm_cpu_s`` the part in Dask's event-loop
  threads (client and the local cluster's scheduler), ``client_work_cpu_s`` the rest (the
  serial sections: codebook, indexes, vectors, reports);
- ``task_cpu_s``: CPU the workers' tasks spent (each task's own thread), ``critical_cpu_s``
  the busiest worker's share per map, ``per_fn`` the same per mapped function,
  ``worker_process_cpu_s`` all CPU of the worker processes (tasks + Dask's event loop,
  nanny, pickling);
- ``serial_fraction``: for the serial run, its CPU outside the per-frame maps and jobs (the
  serial executor counts them like a parallel one) over its whole CPU, with the Amdahl bound
  for 2 workers; for a parallel run, its client work CPU over the serial run's CPU, and
  ``amdahl_bound`` = 1 / (f + (1 - f) / workers), the speed-up if nothing overlapped the
  client's sections; ``cpu_bound``: serial CPU / max(this run's CPU over the cores, its
  longest process), the most the CPU this run spent allows once client and workers overlap;
  ``task_inflation``: the workers' task CPU over the serial run's CPU in the same maps and
  jobs (``per_fn`` lines print the ratio per mapped function);
- ``load_1min`` and ``machine_idle_cores``: the load average and the idle cores (/proc/stat)
  during each run, and ``cores_used``: the CPU all processes of the run got per second of
  wall time, i.e. how much CPU the machine allowed.  (Linux groups a session's processes
  for the scheduler (autogroup): on a busy machine a run gets its group's share, however
  many worker processes it starts, and the wall speed-up stays near 1.)

Run: .venv/bin/python bench/bench_scaleout.py [--quick] [--per-label N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _common import write_result  # noqa: E402

METHODS = ["sig", "src", "thumb-nn"]


def _cpu_ticks() -> tuple[float, float]:
    """(idle, total) jiffies of all cores from /proc/stat."""
    with open("/proc/stat") as f:
        v = [float(x) for x in f.readline().split()[1:]]
    return v[3] + v[4], sum(v[:8])


def _children_cpu() -> dict[int, float]:
    import psutil

    out = {}
    for p in psutil.Process().children(recursive=True):
        try:
            t = p.cpu_times()
            out[p.pid] = t.user + t.system
        except psutil.Error:
            pass
    return out


def _loop_threads_cpu() -> float:
    """CPU of this process's threads other than the main thread and the harness's method
    threads: Dask's client and (local cluster) scheduler event loops, i.e. communication."""
    import threading

    import psutil

    skip = {threading.main_thread().native_id}
    skip |= {t.native_id for t in threading.enumerate() if t.name.startswith("bench-method")}
    return sum(t.user_time + t.system_time for t in psutil.Process().threads() if t.id not in skip)


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _serial_default(train: Path, test: Path, out: Path) -> dict:
    """The serial run in a fresh process with the libraries' default threads (BLAS, numba,
    OpenCV: one per core), to show whether the one-thread serial reference is handicapped."""
    import subprocess

    env = {k: v for k, v in os.environ.items() if k not in _THREAD_VARS}
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the handdb package sets it
    cmd = [sys.executable, __file__, "--serial-default", str(train), str(test), str(out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _serial_default_child(train: str, test: str, out: str) -> int:
    import numba

    from dbtools.database import Database

    train_db, test_db = (Database.open(p).filter(has_color=True) for p in (train, test))
    _run(train_db, test_db, Path(out) / "warm", None)  # numba's cache, imports, page cache
    c0, t0 = time.process_time(), time.perf_counter()
    _run(train_db, test_db, Path(out) / "run", None)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r = {"wall_s": wall, "cpu_s": cpu, "cores_used": cpu / wall}
    r["numba_threads"] = numba.get_num_threads()
    r["answers"] = _predictions(Path(out) / "run")
    print(json.dumps(r))
    return 0


def _predictions(folder: Path) -> list:
    """Every prediction row of every method, without the time column."""
    rows = []
    for m in METHODS:
        for r in (folder / f"predictions_{m}.csv").read_text().splitlines():
            c = r.split(",")
            rows.append(",".join(c[:4] + c[5:]))
    return rows


def _run(train, test, out: Path, ex) -> dict:
    from recognizers.harness import parallel_executor, run_benchmark
    from recognizers.src import methods as src_methods

    src_methods._CACHE.clear()  # every run pays its own feature extraction (fit and queries)
    return run_benchmark(
        train,
        test,
        METHODS,
        "classify",
        out,
        executor=None if ex is None else parallel_executor(ex),
        log=lambda s: None,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 frames per letter (< 5 min)")
    ap.add_argument("--per-label", type=int, default=None, help="frames per letter to import")
    ap.add_argument(
        "--skip-default-threads",
        action="store_true",
        help="leave out the serial run with the libraries' default threads",
    )
    ap.add_argument("--serial-default", nargs=3, help=argparse.SUPPRESS)  # the child run
    args = ap.parse_args()
    if args.serial_default:
        return _serial_default_child(*args.serial_default)
    from dbtools.executor import pin_threads

    pin_threads()  # before numpy's BLAS starts its threads
    from dbtools.database import Database
    from dbtools.datapaths import shared_data_dir
    from dbtools.executor import ProcessExecutor, SerialExecutor, make_executor, new_stats
    from dbtools.importers.asl import import_asl
    from dbtools.split import split_database

    src = shared_data_dir() / "asl-fingerspelling-a"
    if not src.is_dir():
        print(f"skipped: the ASL crops are not at {src} (set HANDDB_DATA)")
        return 0
    per_label = args.per_label or (200 if args.quick else None)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def databases(name: str, n: int | None):
            import_asl(src, tmp / name, max_per_label=n)
            split_database(tmp / name, tmp / f"{name}-train", tmp / f"{name}-test", 2 / 3)
            return tuple(
                Database.open(tmp / f"{name}-{part}").filter(has_color=True)
                for part in ("train", "test")
            )

        train, test = databases("asl", per_label)
        # the warm-up runs on other files, so that no cache of a worker holds a timed frame
        warm_train, warm_test = databases("warm", 6)
        print(
            f"ASL: {len(train)} database / {len(test)} query samples with colour "
            f"({per_label or 'all'} frames per letter); methods {', '.join(METHODS)}",
            flush=True,
        )
        backends = {
            "serial": SerialExecutor,
            "process pool (2 workers)": lambda: ProcessExecutor(2),
            "dask local (1 worker)": lambda: make_executor(scheduler="local:1"),
            "dask local (2 workers)": lambda: make_executor(scheduler="local:2"),
        }
        runs, answers = {}, {}
        for k, (name, make) in enumerate(backends.items()):
            t = time.perf_counter()
            with make() as ex:
                start_s = time.perf_counter() - t
                t = time.perf_counter()
                _run(warm_train, warm_test, tmp / f"warm{k}", ex)
                warm_s = time.perf_counter() - t
                ex.stats = new_stats() | {"scatter_s": 0.0}
                load0, (idle0, tot0) = os.getloadavg()[0], _cpu_ticks()
                kids0, comm0 = _children_cpu(), _loop_threads_cpu()
                c0, t0 = time.process_time(), time.perf_counter()
                res = _run(train, test, tmp / f"run{k}", ex)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                kids1, comm_cpu = _children_cpu(), _loop_threads_cpu() - comm0
                idle1, tot1 = _cpu_ticks()
                st = ex.stats
                ncores = len(os.sched_getaffinity(0))
                runs[name] = r = {
                    "workers": ex.workers,
                    "start_s": start_s,
                    "warm_up_s": warm_s,
                    "wall_s": wall,
                    "client_cpu_s": cpu,
                    "client_comm_cpu_s": comm_cpu,
                    "client_work_cpu_s": cpu - comm_cpu,
                    "task_cpu_s": st["task_cpu_s"],
                    "critical_cpu_s": st["critical_cpu_s"],
                    "task_wall_s": st["task_wall_s"],
                    "tasks": st["tasks"] + st["jobs"],
                    "per_worker_task_cpu_s": list(st["per_worker_cpu_s"].values()),
                    "worker_process_cpu_s": sum(
                        v - kids0.get(pid, 0.0) for pid, v in kids1.items()
                    ),
                    "scatter_s": st.get("scatter_s", 0.0),
                    "load_1min": [load0, os.getloadavg()[0]],
                    "machine_idle_cores": ncores * (idle1 - idle0) / max(tot1 - tot0, 1.0),
                    "cores_used": (cpu + sum(v - kids0.get(pid, 0.0) for pid, v in kids1.items()))
                    / wall,
                    "accuracy": {m: res[m]["accuracy"] for m in METHODS},
                    "per_fn": st.get("per_fn", {}),
                }
            answers[name] = _predictions(tmp / f"run{k}")
            print(
                f"{name:26s} wall {wall:6.1f} s  client CPU {cpu:5.1f} s (Dask loops "
                f"{comm_cpu:4.1f} s)  task CPU "
                f"{r['task_cpu_s']:5.1f} s (busiest worker {r['critical_cpu_s']:5.1f} s, task wall "
                f"{r['task_wall_s']:5.1f} s)  "
                f"worker processes {r['worker_process_cpu_s']:5.1f} s  cores used "
                f"{r['cores_used']:.2f}  load {load0:.1f}  "
                f"idle cores {r['machine_idle_cores']:.2f}  (start {start_s:.1f} s, "
                f"warm-up {warm_s:.1f} s)",
                flush=True,
            )
            ref_fn = runs["serial"]["per_fn"]
            for fname, f in sorted(r["per_fn"].items()):
                ser = ref_fn.get(fname, {}).get("cpu_s")
                vs = "" if name == "serial" or not ser else f" = serial x{f['cpu_s'] / ser:.2f}"
                print(
                    f"    {fname:22s} {f['items']:5d} items  task CPU {f['cpu_s']:5.2f} s{vs}  "
                    f"busiest worker {f['critical_cpu_s']:5.2f} s"
                )
        default = None
        if not args.skip_default_threads:
            default = _serial_default(tmp / "asl-train", tmp / "asl-test", tmp / "default")
            print(
                f"serial, default threads   wall {default['wall_s']:6.1f} s  CPU "
                f"{default['cpu_s']:5.1f} s  cores used {default['cores_used']:.2f} "
                f"(numba threads {default['numba_threads']})",
                flush=True,
            )
    base = runs["serial"]
    if default is not None:
        default["identical_answers"] = default.pop("answers") == answers["serial"]
        default["speedup"] = base["wall_s"] / default["wall_s"]
    ncores = len(os.sched_getaffinity(0))
    for name, r in runs.items():
        r["speedup"] = base["wall_s"] / r["wall_s"]
        r["identical_answers"] = answers[name] == answers["serial"]
        if name == "serial":
            # measured in the serial run itself: the CPU outside the per-frame maps and jobs
            # (what a parallel executor takes over) is its serial section
            f = max(r["client_cpu_s"] - r["task_cpu_s"], 0.0) / r["client_cpu_s"]
            r.update(serial_fraction=f, amdahl_bound=1.0 / (f + (1.0 - f) / 2), cpu_bound=1.0)
            r["task_inflation"] = None
            continue
        serial_cpu = base["client_cpu_s"]
        # the serial fraction: what stayed in the client in this run (codebook k-means, index
        # builds, bookkeeping; not Dask's event loops), as a share of the serial run's CPU
        f = min(r["client_work_cpu_s"] / serial_cpu, 1.0)
        r["serial_fraction"] = f
        r["amdahl_bound"] = 1.0 / (f + (1.0 - f) / r["workers"])  # if nothing overlapped it
        # worker CPU for the work the serial run did in its own maps and jobs
        r["task_inflation"] = r["task_cpu_s"] / max(base["task_cpu_s"], 1e-9)
        # with the client's work beside the workers' (methods side by side), the run's own CPU
        # over the cores, or its longest single process, is what bounds the wall time
        total = r["client_cpu_s"] + r["worker_process_cpu_s"]
        longest = max([r["client_cpu_s"], *r["per_worker_task_cpu_s"]])
        r["cpu_bound"] = serial_cpu / max(total / min(ncores, r["workers"] + 1), longest)
    out = {
        "quick": args.quick,
        "frames_per_letter": per_label,
        "train": len(train),
        "queries": len(test),
        "methods": METHODS,
        "runs": runs,
        "dask_2_over_1": runs["dask local (1 worker)"]["wall_s"]
        / runs["dask local (2 workers)"]["wall_s"],
        "serial_default_threads": default,
    }
    for name, r in runs.items():
        extra = (
            f"  serial fraction {r['serial_fraction']:.3f} (CPU outside the per-frame maps) -> "
            f"Amdahl bound for 2 workers x{r['amdahl_bound']:.2f}"
        )
        if r["task_inflation"] is not None:
            extra = (
                f"  serial fraction {r['serial_fraction']:.3f} -> Amdahl bound "
                f"x{r['amdahl_bound']:.2f}; CPU bound x{r['cpu_bound']:.2f}; worker task CPU / "
                f"serial x{r['task_inflation']:.2f}"
            )
        print(
            f"speed-up {name:26s} wall x{r['speedup']:.2f}{extra}  identical answers: "
            f"{r['identical_answers']}  load {r['load_1min'][0]:.1f}-{r['load_1min'][1]:.1f}"
        )
    if default is not None:
        print(
            f"serial with default threads: wall x{default['speedup']:.2f} of the one-thread serial "
            f"run, CPU x{default['cpu_s'] / base['client_cpu_s']:.2f}, {default['cores_used']:.2f} "
            f"cores used, identical answers: {default['identical_answers']}"
        )
    print(f"dask 2 workers against dask 1 worker: x{out['dask_2_over_1']:.2f}")
    print("wrote", write_result("scaleout" + ("_quick" if args.quick else ""), out))
    print(json.dumps({k: round(v["speedup"], 3) for k, v in runs.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
