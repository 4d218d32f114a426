"""The executor backends give the same results, in order, as the serial reference."""

import os

import numpy as np
import pytest

from dbtools.errors import UserError
from dbtools.executor import ProcessExecutor, SerialExecutor, make_executor


def _work(shared, x):
    # deterministic numeric work that depends on the shared object and the item
    rng = np.random.default_rng(x)
    m = rng.normal(size=(30, 30)) + shared["offset"]
    return float(np.linalg.eigvalsh(m @ m.T).max()), x


SHARED = {"offset": 0.25}


def test_process_pool_matches_serial_in_order():
    items = list(range(23))
    ref = SerialExecutor().map(_work, items, SHARED)
    with ProcessExecutor(2) as ex:
        got = ex.map(_work, items, SHARED)
        assert got == ref
        assert [x for _, x in got] == items
        # the same pool serves a second map with another shared object
        other = {"offset": -1.0}
        assert ex.map(_work, items[:5], other) == SerialExecutor().map(_work, items[:5], other)


def test_local_dask_cluster_matches_serial():
    pytest.importorskip("distributed")
    items = list(range(17))
    ref = SerialExecutor().map(_work, items, SHARED)
    with make_executor(scheduler="local:2") as ex:
        assert ex.workers == 2
        assert ex.map(_work, items, SHARED) == ref
        assert ex.map(_work, [], SHARED) == []


def test_bad_settings_are_user_errors():
    with pytest.raises(UserError, match="--workers"):
        make_executor(workers=0)
    with pytest.raises(UserError, match="Dask scheduler"):
        make_executor(scheduler="tcp://127.0.0.1:1")


def _frame_digest(shared, sample):
    # runs in a worker: the sample was rebuilt there from (database folder, id)
    d = sample.depth_m
    return sample.id, sample.label, float(np.nansum(d)), int(sample.pose.size), shared


def test_samples_travel_as_folder_and_id(tmp_path):
    from dbtools.database import Database
    from dbtools.dbwriter import DatabaseWriter
    from dbtools.executor import SampleRef, _from_ref, _to_ref

    rng = np.random.default_rng(2)
    with DatabaseWriter(tmp_path / "db", sources=["synthetic"], params={}) as w:
        for k in range(9):
            w.add(
                id=f"s{k}",
                label="ab"[k % 2],
                source="synthetic",
                depth_m=rng.uniform(0.5, 1.5, (24, 32)).astype(np.float32),
                pose=np.zeros(27),
            )
    db = Database.open(tmp_path / "db")
    view = db.filter(label="b")  # a view: refs still name rows of the folder
    ref = _to_ref(view[1])
    assert isinstance(ref, SampleRef) and ref[1] == view[1].id
    assert _from_ref(ref).id == view[1].id and _to_ref(7) == 7
    want = SerialExecutor().map(_frame_digest, list(view), "x")
    with ProcessExecutor(2) as ex:
        assert ex.map(_frame_digest, list(view), "x") == want
    assert [w[0] for w in want] == list(view.ids)


def test_perturbed_copies_reach_workers_with_their_own_frames(tmp_path):
    """A perturbed sample is the same class as a stored one; sent as (folder, id), a worker
    would read the unperturbed file and every robustness level would score the same."""
    from dbtools.database import Database
    from dbtools.dbwriter import DatabaseWriter
    from dbtools.executor import SampleRef, _to_ref
    from recognizers.perturb import parse_perturb, perturb_sample

    rng = np.random.default_rng(3)
    with DatabaseWriter(tmp_path / "db", sources=["synthetic"], params={}) as w:
        for k in range(4):
            w.add(
                id=f"s{k}",
                label="a",
                source="synthetic",
                depth_m=rng.uniform(0.5, 1.5, (24, 32)).astype(np.float32),
                pose=np.zeros(27),
            )
    db = Database.open(tmp_path / "db")
    (p,) = [q for q in parse_perturb("noise:8") if q.kind != "none"]
    moved = [perturb_sample(s, p) for s in db]
    assert not any(isinstance(_to_ref(s), SampleRef) for s in moved)
    want = SerialExecutor().map(_frame_digest, moved, "x")
    assert want != SerialExecutor().map(_frame_digest, list(db), "x")  # the noise is there
    with ProcessExecutor(2) as ex:
        assert ex.map(_frame_digest, moved, "x") == want


def _whoami(shared, x):
    import os

    return x * shared["offset"], os.getpid()


def test_dask_shares_through_a_file_counts_work_and_runs_jobs(tmp_path):
    """A local cluster's tasks carry the path of the pickled shared object (removed after the
    map); the counters hold every task and the CPU of each worker; submit runs one job."""
    pytest.importorskip("distributed")
    import os

    from dbtools.executor import SharedRef, _load_shared

    with make_executor(scheduler="local:2") as ex:
        got = ex.map(_whoami, list(range(40)), SHARED)
        assert [v for v, _ in got] == [x * 0.25 for x in range(40)]
        assert os.getpid() not in {pid for _, pid in got}  # the work ran in the workers
        assert os.listdir(ex.shared_dir) == []  # the shared file is gone after the map
        st = ex.stats
        assert st["maps"] == 1 and st["tasks"] == 2 * ex.chunks_per_worker
        assert set(st["per_worker_cpu_s"]) <= {pid for _, pid in got}
        assert 0.0 <= st["critical_cpu_s"] <= st["task_cpu_s"]
        assert ex.submit(_work, SHARED, 3).result() == _work(SHARED, 3)
        assert ex.stats["jobs"] == 1
    ref = tmp_path / "shared.pkl"
    ref.write_bytes(__import__("pickle").dumps({"offset": 2.0}))
    assert _load_shared(SharedRef(str(ref))) == {"offset": 2.0}
    assert _load_shared(SHARED) is SHARED


def test_bad_local_cluster_size_is_a_user_error():
    pytest.importorskip("distributed")
    with pytest.raises(UserError, match="local:N"):
        make_executor(scheduler="local:two")


def _worker_setup():
    import os

    import numba
    from threadpoolctl import threadpool_info

    return (
        os.environ.get("MALLOC_TRIM_THRESHOLD_"),
        {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
        numba.get_num_threads(),
        sorted({i["num_threads"] for i in threadpool_info()}),
    )


def test_local_cluster_workers_allocate_like_the_serial_run_on_one_thread():
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 by default, which makes every frame-sized
    array a fresh mmap (a quarter more CPU per frame task); the local cluster's workers must
    not have it, and every library in them runs one thread."""
    pytest.importorskip("distributed")
    with make_executor(scheduler="local:2") as ex:
        seen = ex.client.run(_worker_setup)
    assert len(seen) == 2
    for trim, env, numba_threads, pools in seen.values():
        assert trim is None
        assert env == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
        assert numba_threads == 1 and pools == [1]


def test_local_cluster_leaves_the_clients_environment_and_numba_alone(monkeypatch):
    """The nanny sets its workers' environment with os.environ.update in the client's own
    process; numba there then refuses to compile anything new once its threads run (a new
    NUMBA_NUM_THREADS), and the client's libraries would be pinned to one thread."""
    pytest.importorskip("distributed")
    import numba
    import numpy as np

    @numba.njit(parallel=True)
    def total(x):
        s = 0.0
        for i in numba.prange(len(x)):
            s += x[i]
        return s

    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        monkeypatch.delenv(v, raising=False)
    assert total(np.ones(100)) == 100.0  # numba's threads run in this process
    before = dict(os.environ)
    with make_executor(scheduler="local:1") as ex:
        assert ex.workers == 1
        assert dict(os.environ) == before

    @numba.njit(parallel=True)
    def total2(x):
        s = 0.0
        for i in numba.prange(len(x)):
            s += 2 * x[i]
        return s

    assert total2(np.ones(100)) == 200.0  # a new compilation in this process still works
