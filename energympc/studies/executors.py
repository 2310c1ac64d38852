"""Run independent study tasks serially, on a local process pool, or through dask.distributed.

Stable API (also used by the robustness study of ``energympc run``)::

    rows = run_tasks(fn, tasks, executor="local", workers=None, store=None, progress=True)

``fn`` is a top-level (picklable) function ``task dict -> row dict``; every task carries a unique
string ``task_id``. Executors: ``"serial"``, ``"local"`` (process pool, ``workers`` = cores by
default), ``"dask-local"`` (a real ``dask.distributed.LocalCluster``) and ``"dask://HOST:PORT"``
(a running scheduler). With a :class:`~energympc.studies.store.ResultStore`, every row is written
as soon as its run finishes and tasks already in the store are not run again (resume).

A task that raises does not stop the study: its row is ``{"task_id": ..., "error": "..."}``,
returned but not stored (so a resume retries it). Rows come back in the order of ``tasks``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import re
import sys
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass

from ..errors import InputError
from .store import ResultStore

#: the forms of ``--executor``: the named ones, then a running scheduler's address
EXECUTORS = ("serial", "local", "dask-local", "dask://HOST:PORT")
_DASK_URL = re.compile(r"^dask://(?P<host>[A-Za-z0-9_.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})$")


@dataclass(frozen=True)
class ExecutorSpec:
    kind: str  # serial | local | dask-local | dask
    address: str | None = None  # tcp://HOST:PORT for kind == "dask"


def parse_executor(text: str) -> ExecutorSpec:
    """Validate an ``--executor`` string (before anything is run or written)."""
    if text in EXECUTORS[:-1]:
        return ExecutorSpec(text)
    m = _DASK_URL.match(text or "")
    if m and 0 < int(m["port"]) < 65536:
        return ExecutorSpec("dask", f"tcp://{m['host']}:{int(m['port'])}")
    named = ", ".join(EXECUTORS[:-1])
    raise InputError(f"--executor: expected one of {named} or {EXECUTORS[-1]}, got {text!r}")


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _safe_call(fn: Callable[[dict], dict], task: dict) -> dict:
    """Run one task; an exception becomes an ``error`` row instead of killing the study."""
    try:
        row = dict(fn(task))
    except Exception as e:  # noqa: BLE001 - reported per task, the study goes on
        last = traceback.extract_tb(e.__traceback__)[-1]
        where = f"{os.path.basename(last.filename)}:{last.lineno}"
        return {"task_id": task["task_id"], "error": f"{type(e).__name__}: {e} ({where})"}
    row["task_id"] = task["task_id"]
    return row


def _check_tasks(tasks: Iterable[dict]) -> list[dict]:
    tasks = list(tasks)
    seen = set()
    for i, t in enumerate(tasks):
        tid = t.get("task_id") if isinstance(t, dict) else None
        if not isinstance(tid, str) or not tid:
            raise InputError(f"tasks[{i}]: key 'task_id': expected a non-empty string")
        if tid in seen:
            raise InputError(f"tasks[{i}]: key 'task_id': duplicate id {tid!r}")
        seen.add(tid)
    return tasks


def _progress(total: int, done: int, enabled: bool, desc: str):
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional: no bar, same results
        return None
    return tqdm(total=total, initial=done, file=sys.stderr, disable=not enabled, desc=desc,
                unit="run", dynamic_ncols=True, leave=False)  # fmt: skip


def run_tasks(
    fn: Callable[[dict], dict],
    tasks: Iterable[dict],
    *,
    executor: str = "local",
    workers: int | None = None,
    store: ResultStore | None = None,
    progress: bool = True,
    on_result: Callable[[dict], None] | None = None,
    desc: str = "runs",
) -> list[dict]:
    """Run ``fn`` on every task not already finished in ``store``; rows in task order.

    ``on_result(row)`` is called in the parent after each new row is stored (a hook for progress
    reporting; if it raises, the study stops there and finished rows stay in the store).
    """
    spec = parse_executor(executor)
    tasks = _check_tasks(tasks)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers: expected a positive integer, got {workers!r}")
    workers = workers or default_workers()
    with _dask_client(spec, workers) as client:  # connect first: an unreachable scheduler
        finished: dict[str, dict] = {}  # must fail before anything is written
        if store is not None:
            store.open()
            wanted = {t["task_id"] for t in tasks}
            finished = {k: v for k, v in store.rows().items() if k in wanted}
        pending = [t for t in tasks if t["task_id"] not in finished]
        bar = _progress(len(tasks), len(finished), progress, desc)

        def collect(row: dict) -> None:
            finished[row["task_id"]] = row
            if store is not None and "error" not in row:
                store.append(row)
            if bar is not None:
                bar.update(1)
            if on_result is not None:
                on_result(row)

        try:
            if not pending:
                pass
            elif client is not None:
                _run_dask(client, fn, pending, collect)
            elif spec.kind == "serial" or workers == 1:
                for t in pending:
                    collect(_safe_call(fn, t))
            else:
                _run_pool(fn, pending, min(workers, len(pending)), collect)
        finally:
            if bar is not None:
                bar.close()
    return [finished[t["task_id"]] for t in tasks if t["task_id"] in finished]


def _mp_context():
    # fork: workers inherit the parent's imported modules and already-loaded compiled solvers,
    # so nothing is re-imported or rebuilt per worker (spawn where fork does not exist).
    methods = mp.get_all_start_methods()
    return mp.get_context("fork" if "fork" in methods else "spawn")


def _die_with_parent() -> None:
    """Pool worker initialiser: on Linux, ask for SIGTERM when the parent dies, so that a study
    killed with SIGKILL leaves no orphaned workers behind."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
            if os.getppid() == 1:  # the parent already died before prctl took effect
                os._exit(1)
        except OSError:
            pass


def _run_pool(fn, pending, workers, collect):
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context(),
                               initializer=_die_with_parent)  # fmt: skip
    try:
        running = {pool.submit(_safe_call, fn, t) for t in pending}
        while running:
            done, running = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                collect(fut.result())
    finally:
        # On an interrupt (or a raising hook) do not wait for queued runs.
        pool.shutdown(wait=True, cancel_futures=True)


_SESSIONS: dict[tuple, object] = {}


@contextmanager
def executor_session(executor: str, workers: int | None = None):
    """Keep one dask cluster/client open for every :func:`run_tasks` call inside the block (a
    study calls it several times: anchors, then the sweep); a no-op for the other executors."""
    spec = parse_executor(executor)
    workers = workers or default_workers()
    key = (spec, workers)
    if spec.kind not in ("dask-local", "dask") or key in _SESSIONS:
        yield
        return
    with _dask_client(spec, workers) as client:
        _SESSIONS[key] = client
        try:
            yield
        finally:
            _SESSIONS.pop(key, None)


@contextmanager
def _dask_client(spec: ExecutorSpec, workers: int):
    """A connected dask client for the dask executors (None otherwise); closed on exit unless
    it belongs to an enclosing :func:`executor_session`."""
    if spec.kind not in ("dask-local", "dask"):
        yield None
        return
    if (spec, workers) in _SESSIONS:
        yield _SESSIONS[(spec, workers)]
        return
    try:
        import logging

        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError(
            "--executor: dask executors need dask[distributed] (pip install 'energympc[dask]')"
        ) from None
    cluster = None
    if spec.kind == "dask-local":
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True,
            dashboard_address=None, silence_logs=logging.ERROR,
        )  # fmt: skip
        client = Client(cluster)
    else:
        try:
            client = Client(spec.address, timeout="3s")
        except (OSError, TimeoutError) as e:
            raise InputError(
                f"--executor: dask scheduler {spec.address} unreachable ({type(e).__name__})"
            ) from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _run_dask(client, fn, pending, collect):
    from distributed import as_completed

    futures = client.map(
        _safe_call, [fn] * len(pending), pending, pure=False,
        key=[f"energympc-{t['task_id']}-{os.getpid()}-{i}" for i, t in enumerate(pending)],
    )  # fmt: skip
    try:
        for fut in as_completed(futures):
            collect(fut.result())
    finally:
        for fut in futures:
            fut.cancel()
