"""Methods side by side on a parallel executor: one client thread per recognizer class, the
answers, the results' order and the log lines exactly the serial run's; workers rebuild a
stored sample from (folder, id) with every attribute of the serial run's sample."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from test_bench_harness import _make_db

from dbtools.executor import ProcessExecutor, SerialExecutor
from recognizers.harness import _each_method, parallel_executor, run_benchmark


class _Pool:
    """A parallel executor for ``_each_method``: not in the caller's process."""

    in_process = False


class _Runner:
    pool = _Pool()


class _A:
    pass


class _B:
    pass


def test_methods_of_different_classes_run_at_once_and_come_back_in_order():
    """Method "a1" waits until "b1" (another class) has started: run one after another, it
    would time out.  "a2" (the class of "a1") must not start before "a1" has finished."""
    b_started, a1_done = threading.Event(), threading.Event()
    order: list[str] = []

    def one(name, rec, quiet):
        assert quiet  # log lines are collected and printed by the caller, in order
        order.append(f"start {name}")
        if name == "a1":
            assert b_started.wait(30), "b1 did not run beside a1"
            a1_done.set()
        elif name == "b1":
            b_started.set()
        elif name == "a2":
            assert a1_done.is_set(), "a2 started before a1 of its own class ended"
        return {"m": name}, {name: np.zeros(1)}, None, [f"line of {name}"]

    recs = [("a1", _A()), ("b1", _B()), ("a2", _A())]
    logged: list[str] = []
    got = list(_each_method(recs, one, _Runner(), logged.append))
    assert [g[0] for g in got] == ["a1", "b1", "a2"]
    assert [g[1] for g in got] == [{"m": "a1"}, {"m": "b1"}, {"m": "a2"}]
    assert logged == ["line of a1", "line of b1", "line of a2"]
    assert order.index("start a2") > order.index("start a1")


def test_a_failing_method_raises_in_order_and_skips_the_rest_of_its_class():
    ran: list[str] = []

    def one(name, rec, quiet):
        ran.append(name)
        if name == "a1":
            raise ValueError("broken a1")
        return {"m": name}, {}, None, []

    recs = [("b1", _B()), ("a1", _A()), ("a2", _A())]
    it = _each_method(recs, one, _Runner(), lambda s: None)
    assert next(it)[0] == "b1"
    with pytest.raises(ValueError, match="broken a1"):
        next(it)
    assert "a2" not in ran


def test_serial_executor_keeps_one_method_after_another():
    running = threading.Lock()

    def one(name, rec, quiet):
        assert not quiet  # logged as they happen
        assert running.acquire(blocking=False), "two methods at once in a serial run"
        try:
            return {"m": name}, {}, None, []
        finally:
            running.release()

    class Serial:
        pool = SerialExecutor()

    recs = [("a1", _A()), ("b1", _B())]
    assert [g[0] for g in _each_method(recs, one, Serial(), print)] == ["a1", "b1"]
    assert [g[0] for g in _each_method(recs, one, None, print)] == ["a1", "b1"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("lanes")
    return _make_db(root / "train", 4, 21), _make_db(root / "test", 3, 22, bad=True), root


def _predictions(out, name):
    rows = (out / f"predictions_{name}.csv").read_text().splitlines()
    return [",".join(r.split(",")[:4] + r.split(",")[5:]) for r in rows]  # all but the time


def test_side_by_side_methods_give_the_serial_report(small):
    """Two SIG methods (one class, one thread, in order) beside thumb-nn on a process pool:
    the predictions, the results' keys and the log lines are the serial run's."""
    train, test, root = small
    methods = ["sig", "thumb-nn", "sig-exact"]
    ref_log: list[str] = []
    ref = run_benchmark(train, test, methods, "classify", root / "serial", log=ref_log.append)
    par_log: list[str] = []
    with ProcessExecutor(2) as ex:
        par = run_benchmark(
            train,
            test,
            methods,
            "classify",
            root / "pool",
            executor=parallel_executor(ex),
            log=par_log.append,
        )
        assert ex.stats["per_fn"]["predict_timed"]["items"] == len(methods) * len(test)
    assert [k for k in par if k != "_run"] == methods
    for name in methods:
        assert _predictions(root / "pool", name) == _predictions(root / "serial", name)
        assert par[name]["accuracy"] == ref[name]["accuracy"]
    strip = [line.split(", query")[0] for line in par_log]  # query times differ
    assert strip == [line.split(", query")[0] for line in ref_log]
    saved = json.loads((root / "pool" / "results.json").read_text())
    assert list(saved)[1:] == methods


def test_a_worker_rebuilds_a_stored_sample_exactly(small, tmp_path):
    """(folder, id) -> the sample a serial loop over the database gives, every attribute;
    a folder rebuilt in place (new poses file) is read again, not served from memory."""
    import os
    import shutil

    from dbtools import dbformat
    from dbtools.database import Database
    from dbtools.executor import _from_ref, _to_ref

    train, _, _ = small
    folder = tmp_path / "copy"
    shutil.copytree(train.root, folder)
    db = Database.open(folder)
    for s in db:
        w = _from_ref(_to_ref(s))
        assert w is not s
        for k, v in vars(s).items():
            if isinstance(v, np.ndarray):
                np.testing.assert_array_equal(getattr(w, k), v)
            else:
                assert getattr(w, k) == v, k
        np.testing.assert_array_equal(w.depth_m, s.depth_m)
    first = db[0]
    w = _from_ref(_to_ref(first))
    w.pose[:] = 99.0  # a task that writes into its sample's pose changes no later sample
    assert not np.any(_from_ref(_to_ref(first)).pose == 99.0)
    # rebuild the folder with other labels: the worker's memory of it must be dropped
    table = db.table.copy()
    table["label"] = "other"
    poses = folder / dbformat.POSES
    st = os.stat(poses)
    table.to_parquet(poses, index=False)
    os.utime(poses, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert _from_ref(_to_ref(first)).label == "other"
