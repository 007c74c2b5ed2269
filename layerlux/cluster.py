"""Scale-out on dask.distributed: batch fits and Monte Carlo chunks on a cluster, or on this machine's cores.

An optional part: ``pip install 'layerlux[cluster]'`` brings ``dask.distributed``.
Every batch runs through :func:`open_client`: with a scheduler's address, on
that cluster (``dask scheduler`` on one machine, ``dask worker ADDRESS`` on
each of the others); without one, on a :class:`distributed.LocalCluster` of
``jobs`` worker processes, the same code either way.

- Tasks are keyed by the content of their inputs (:func:`content_key`): a
  task that finished has a record in the batch's folder (:class:`TaskRecords`,
  written atomically as it finishes), so a rerun after a crash does only what
  is missing; a task whose worker is lost is run again by the scheduler
  (``retries``), and a record says which worker ran it and for how long.
- Monte Carlo work is split into independent, seeded chunks
  (:func:`layerlux.profiles.montecarlo.simulate`'s ``chunk_map``) merged in
  chunk order: the same bits on 1, 2 or 3 workers as in one process.
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterable

__all__ = ["require_dask", "open_client", "chunk_map", "content_key", "TaskRecords", "run_items", "INSTALL"]

INSTALL = "pip install 'layerlux[cluster]'"
#: times the scheduler runs a task again after its worker was lost
RETRIES = 3


def require_dask():
    """The ``distributed`` module, or a one-line error saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise ValueError(f"running on a cluster needs dask.distributed: {INSTALL}") from None
    return distributed


@contextmanager
def open_client(scheduler: str | None = None, jobs: int = 1, *, say: Callable[[str], Any] | None = None):
    """A :class:`distributed.Client`: of the scheduler at ``scheduler``, or of a local cluster of ``jobs``
    single-threaded worker processes (closed again on exit).  ``say`` gets one line with the dashboard's address."""
    distributed = require_dask()
    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    cluster = None
    if scheduler:
        _reachable(scheduler)
        try:
            client = distributed.Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler {scheduler}: cannot connect: {str(exc).splitlines()[0]}") from None
        where = f"the scheduler at {scheduler}, {len(client.scheduler_info().get('workers', {}))} workers"
    else:
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
        cluster = distributed.LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)  # fmt: skip
        client = distributed.Client(cluster)
        where = f"a local cluster of {jobs} worker process{'es' if jobs != 1 else ''}"
    try:
        say(f"dask: {where}; dashboard {client.dashboard_link}")
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _reachable(scheduler: str) -> None:
    """A one-line error at once where a tcp:// scheduler's port refuses connections (dask itself retries until
    its 10 s timeout); other addresses and slow answers are left to dask."""
    import socket
    from urllib.parse import urlsplit

    if not scheduler.startswith("tcp://"):
        return
    try:
        parts = urlsplit(scheduler)
        host, port = parts.hostname, parts.port
    except ValueError:
        return
    if not host or port is None:
        return
    try:
        socket.create_connection((host, port), timeout=2.0).close()
    except ConnectionRefusedError:
        raise ValueError(f"--scheduler {scheduler}: cannot connect: connection refused") from None
    except OSError:
        return  # unreachable or slow: dask says so after its own timeout


def chunk_map(client, *, retries: int = RETRIES):
    """A ``chunk_map`` for :func:`layerlux.profiles.montecarlo.simulate` that runs the chunks on ``client``'s
    workers and yields ``(index, result)`` as they finish."""
    distributed = require_dask()

    def mapper(fn, chunks) -> Iterable:
        futures = client.map(fn, list(chunks), pure=False, retries=retries)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut, result in distributed.as_completed(futures, with_results=True):
            yield index[fut.key], result

    return mapper


def content_key(*parts: Any) -> str:
    """A 20-hex-digit key of the parts: bytes as they are, a path by its file's bytes, anything else as JSON."""
    h = hashlib.blake2b(digest_size=10)
    for part in parts:
        if isinstance(part, bytes):
            data = part
        elif isinstance(part, Path):
            data = part.read_bytes()
        else:
            data = json.dumps(part, sort_keys=True, default=str).encode()
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


class TaskRecords:
    """One JSON record per finished task in ``folder`` (named by its key), each written atomically."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.json"

    def get(self, key: str) -> dict | None:
        try:
            return json.loads(self.path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def reusable(self, key: str, still_good: Callable[[dict], bool] = lambda row: True) -> dict | None:
        """The recorded row of ``key`` if there is one and ``still_good`` accepts it, else None."""
        row = self.get(key)
        return row if row is not None and still_good(row) else None

    def pending(self, items: list[tuple[str, tuple]], still_good: Callable[[dict], bool] = lambda row: True) -> int:
        """How many of the ``(key, args)`` items have no reusable record (a cluster is worth starting for them)."""
        return sum(self.reusable(key, still_good) is None for key, _ in items)

    def put(self, key: str, row: dict) -> None:
        from layerlux.profiles.layer import write_text_atomic

        self.folder.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.path(key), json.dumps(row, default=str) + "\n")


def _timed(fn, args):
    """Run ``fn(*args)`` on a worker and add its wall time and the worker's name to the row it returns."""
    t0 = time.perf_counter()
    row = dict(fn(*args))
    try:
        from distributed import get_worker

        worker = get_worker()
        row["worker"] = str(worker.name if worker.name is not None else worker.address)
    except (ImportError, ValueError):
        row["worker"] = "local"
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


def run_items(client, fn: Callable[..., dict], items: list[tuple[str, tuple]], records: TaskRecords, *,
              failed: Callable[[dict], bool] = lambda row: False, still_good: Callable[[dict], bool] = lambda row: True,
              progress: Callable[[int, int, int, int], Any] | None = None, retries: int = RETRIES) -> list[dict]:  # fmt: skip
    """Run ``fn(*args)`` for every ``(key, args)`` not yet recorded, on ``client`` (None: here, one after another);
    record each row as it finishes; return every item's row in order (``"reused": True`` for a recorded one).

    ``progress(done, failed, running, total)`` after each (``running``: the tasks on the workers now; without a
    client, the ones still to do); ``failed(row)`` says whether a row counts as failed;
    ``still_good(row)`` whether a recorded row may be reused (e.g. its output file is still there).
    """
    rows: list[dict | None] = [None] * len(items)
    todo = []
    for i, (key, _) in enumerate(items):
        old = records.reusable(key, still_good)
        if old is not None:
            rows[i] = dict(old, reused=True)
        else:
            todo.append(i)
    n_done = len(items) - len(todo)
    n_failed = sum(bool(failed(r)) for r in rows if r is not None)
    if client is None:
        finished = ((i, _timed(fn, items[i][1])) for i in todo)

        def running() -> int:
            return len(items) - n_done
    else:
        distributed = require_dask()
        futures = {client.submit(_timed, fn, items[i][1], key=f"layerlux-{items[i][0]}", pure=False,
                                 retries=retries): i for i in todo}  # fmt: skip
        finished = ((futures[fut], fut.result()) for fut in distributed.as_completed(list(futures)))

        def running() -> int:  # tasks the scheduler has on its workers now
            try:
                return sum(len(v) for v in client.processing().values())
            except Exception:  # an older scheduler without the call: the tasks still to finish
                return len(items) - n_done

    if progress:
        progress(n_done, n_failed, running(), len(items))
    for i, row in finished:
        records.put(items[i][0], row)
        rows[i] = row
        n_done += 1
        n_failed += bool(failed(row))
        if progress:
            progress(n_done, n_failed, running(), len(items))
    return rows  # type: ignore[return-value]
