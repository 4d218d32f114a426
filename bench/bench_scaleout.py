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
Each backend first does a warm-up run on a separate small database (worker start-up, imports,
numba's cache, the database open; reported, not timed), so the timed runs start equal.

Beside the wall time, for the machine this runs on (2 cores shared with other work):
- ``client_cpu_s``: CPU of this process (the serial sections: codebook, indexes, reports, and
  the Dask scheduler and client);
- ``task_cpu_s``: CPU the workers' tasks spent (each task's own thread), ``critical_cpu_s``
  the busiest worker's share per map, ``worker_process_cpu_s`` all CPU of the worker
  processes (tasks + Dask's event loop, nanny, pickling);
- ``cpu_speedup``: serial CPU / (client CPU + critical task CPU), the speed-up the run would
  have had with a free core per process; ``amdahl_bound``: the most the serial sections allow
  (this run's client CPU taken as the serial section, the rest of the serial run's CPU split
  evenly over the workers);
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
        train, test, METHODS, "classify", out, executor=parallel_executor(ex), log=lambda s: None
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 frames per letter (< 5 min)")
    ap.add_argument("--per-label", type=int, default=None, help="frames per letter to import")
    args = ap.parse_args()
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
                kids0 = _children_cpu()
                c0, t0 = time.process_time(), time.perf_counter()
                res = _run(train, test, tmp / f"run{k}", ex)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                kids1 = _children_cpu()
                idle1, tot1 = _cpu_ticks()
                st = ex.stats
                ncores = len(os.sched_getaffinity(0))
                runs[name] = r = {
                    "workers": ex.workers,
                    "start_s": start_s,
                    "warm_up_s": warm_s,
                    "wall_s": wall,
                    "client_cpu_s": cpu,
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
                }
            answers[name] = _predictions(tmp / f"run{k}")
            print(
                f"{name:26s} wall {wall:6.1f} s  client CPU {cpu:5.1f} s  task CPU "
                f"{r['task_cpu_s']:5.1f} s (busiest worker {r['critical_cpu_s']:5.1f} s, task wall "
                f"{r['task_wall_s']:5.1f} s)  "
                f"worker processes {r['worker_process_cpu_s']:5.1f} s  cores used "
                f"{r['cores_used']:.2f}  load {load0:.1f}  "
                f"idle cores {r['machine_idle_cores']:.2f}  (start {start_s:.1f} s, "
                f"warm-up {warm_s:.1f} s)",
                flush=True,
            )
    base = runs["serial"]
    for name, r in runs.items():
        r["speedup"] = base["wall_s"] / r["wall_s"]
        r["identical_answers"] = answers[name] == answers["serial"]
        if name == "serial":
            r["cpu_speedup"] = 1.0
            r["amdahl_bound"] = 1.0
            continue
        r["cpu_speedup"] = base["client_cpu_s"] / (r["client_cpu_s"] + r["critical_cpu_s"])
        # the client's CPU in this run is the serial section; the rest of the serial run's
        # CPU, split evenly over the workers, is the best the parallel part can do
        rest = max(base["client_cpu_s"] - r["client_cpu_s"], 0.0)
        r["amdahl_bound"] = base["client_cpu_s"] / (r["client_cpu_s"] + rest / r["workers"])
    out = {
        "quick": args.quick,
        "frames_per_letter": per_label,
        "train": len(train),
        "queries": len(test),
        "methods": METHODS,
        "runs": runs,
        "dask_2_over_1": runs["dask local (1 worker)"]["wall_s"]
        / runs["dask local (2 workers)"]["wall_s"],
    }
    for name, r in runs.items():
        print(
            f"speed-up {name:26s} wall x{r['speedup']:.2f}  CPU x{r['cpu_speedup']:.2f} "
            f"(Amdahl bound x{r['amdahl_bound']:.2f})  identical answers: "
            f"{r['identical_answers']}  load {r['load_1min'][0]:.1f}-{r['load_1min'][1]:.1f}"
        )
    print(f"dask 2 workers against dask 1 worker: x{out['dask_2_over_1']:.2f}")
    print("wrote", write_result("scaleout" + ("_quick" if args.quick else ""), out))
    print(json.dumps({k: round(v["speedup"], 3) for k, v in runs.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
