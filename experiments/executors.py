"""Where the runs of a batch execute: this process, a local process pool, or a Dask cluster.

Every executor has the same small interface, :meth:`Executor.run`: call ``fn(arg)`` for each
``(key, arg)`` item and report each outcome to ``on_done(key, ok, value)`` in the calling
thread, as it arrives (``value`` is the result, or a traceback text when ``ok`` is false).
``run`` returns ``False`` as soon as ``stop`` is set (pending items are cancelled, running ones
abandoned) and ``True`` when every item has been reported. The results are the same whichever
executor runs them: a run's randomness comes from its own configuration only.

- :class:`SerialExecutor`: in this process, one after the other (easy to debug; a Ctrl-C
  interrupts the running item).
- :class:`LocalPoolExecutor`: ``concurrent.futures.ProcessPoolExecutor`` with workers that
  ignore SIGINT (the batch decides what a Ctrl-C does). A worker process that dies (killed, or
  ``os._exit``) breaks the pool; the items that had started are then rerun one at a time, each
  alone in a fresh pool, so that the one that kills its process is reported as failed (with its
  exit code) and the others complete; the rest go on in parallel.
- :class:`DaskExecutor`: Dask distributed, on a scheduler at an address or on a
  ``LocalCluster`` it starts. A worker that dies is replaced by the nanny and the item retried by
  Dask; an item that keeps killing workers is reported failed (``KilledWorker``).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import os
import shutil
import signal
import tempfile
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from slipctl.errors import ConfigError

Item = tuple[str, Any]
OnDone = Callable[[str, bool, Any], None]

_POLL_S = 0.1


class Executor(Protocol):
    """Runs ``fn`` over items; see the module docstring."""

    name: str
    workers: int

    def run(self, fn: Callable[[Any], Any], items: Sequence[Item], on_done: OnDone,
            stop: threading.Event) -> bool: ...

    def close(self) -> None: ...


class SerialExecutor:
    """Runs every item in this process, in order."""

    name = "serial"
    workers = 1

    def run(self, fn: Callable[[Any], Any], items: Sequence[Item], on_done: OnDone,
            stop: threading.Event) -> bool:
        for key, arg in items:
            if stop.is_set():
                return False
            try:
                value = fn(arg)
            except Exception:
                on_done(key, False, traceback.format_exc())
            else:
                on_done(key, True, value)
        return not stop.is_set()

    def close(self) -> None:
        pass


# --- local process pool ------------------------------------------------------------------------


def _worker_init() -> None:
    # A Ctrl-C in the terminal reaches the whole process group; the parent decides.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _marked_call(fn: Callable[[Any], Any], arg: Any, marker: str) -> Any:
    """Leave ``marker`` (a file) behind before calling ``fn``, so the parent can tell which
    items had started if this process dies."""
    with open(marker, "wb"):
        pass
    return fn(arg)


def _exit_code(proc: Any, timeout_s: float = 5.0) -> int | None:
    """The exit code of a worker that died, or None if it is not known within ``timeout_s``.

    The pool's own management thread reaps a broken pool's workers at the same time. Of two
    threads waiting on one child, only one gets its status; the other's ``join`` returns with
    the code not yet recorded, so ask again until the first has recorded it.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        proc.join(max(0.0, deadline - time.monotonic()))
        code = proc.exitcode
        if code is not None or time.monotonic() >= deadline:
            return code
        time.sleep(0.01)


def _exit_text(code: int | None) -> str:
    if code is None:
        return "exit code unknown"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class LocalPoolExecutor:
    """A local pool of ``workers`` processes (see the module docstring)."""

    name = "process pool"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ConfigError(f"workers = {workers} must be at least 1")
        self.workers = workers

    def _pool(self, n: int) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=n, initializer=_worker_init)

    @staticmethod
    def _processes(pool: cf.ProcessPoolExecutor) -> list[Any]:
        # The pool's worker processes (private attribute, stable since Python 3.8).
        return list((getattr(pool, "_processes", None) or {}).values())

    def _abandon(self, pool: cf.ProcessPoolExecutor, procs: list[Any]) -> None:
        """Stop a pool now: terminate its workers, cancel what is queued, do not wait."""
        procs = procs + [p for p in self._processes(pool) if p not in procs]
        for p in procs:
            if p.is_alive():
                p.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + 1.0
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()

    def _parallel(self, fn: Callable[[Any], Any], items: Sequence[Item], on_done: OnDone,
                  stop: threading.Event, marks: str) -> tuple[bool, list[Item]]:
        """Run ``items`` on a fresh pool. Returns (broken, items not reported)."""
        pool = self._pool(min(self.workers, len(items)))
        futures: dict[cf.Future[Any], Item] = {}
        for key, arg in items:
            fut = pool.submit(_marked_call, fn, arg, os.path.join(marks, key))
            futures[fut] = (key, arg)
        procs = self._processes(pool)
        pending = set(futures)
        broken = False
        try:
            while pending:
                if stop.is_set():
                    self._abandon(pool, procs)
                    return False, [futures[f] for f in pending]
                done, pending = cf.wait(pending, timeout=_POLL_S, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    key, _ = futures[fut]
                    try:
                        value = fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                        pending.add(fut)
                        continue
                    except cf.CancelledError:
                        pending.add(fut)
                        continue
                    except Exception:
                        on_done(key, False, traceback.format_exc())
                    else:
                        on_done(key, True, value)
                if broken:
                    break
        finally:
            if broken or stop.is_set():
                self._abandon(pool, procs)
            else:
                pool.shutdown(wait=True)
        return broken, [futures[f] for f in pending]

    def _alone(self, fn: Callable[[Any], Any], item: Item, on_done: OnDone,
               stop: threading.Event, marks: str) -> None:
        """Run one item alone in a fresh one-process pool; a broken pool is its fault."""
        key, arg = item
        pool = self._pool(1)
        fut = pool.submit(_marked_call, fn, arg, os.path.join(marks, key))
        procs = self._processes(pool)
        clean = False
        try:
            while not stop.is_set():
                try:
                    value = fut.result(timeout=_POLL_S)
                except cf.TimeoutError:
                    continue
                except cf.process.BrokenProcessPool:
                    code = _exit_code(procs[0]) if procs else None
                    on_done(key, False, f"the worker process running this run died "
                                        f"({_exit_text(code)})\n")
                except Exception:
                    clean = True
                    on_done(key, False, traceback.format_exc())
                else:
                    clean = True
                    on_done(key, True, value)
                return
        finally:
            if clean:
                pool.shutdown(wait=True)
            else:
                self._abandon(pool, procs)

    def run(self, fn: Callable[[Any], Any], items: Sequence[Item], on_done: OnDone,
            stop: threading.Event) -> bool:
        marks = tempfile.mkdtemp(prefix="slipctl-started-")
        try:
            remaining = list(items)
            while remaining:
                broken, left = self._parallel(fn, remaining, on_done, stop, marks)
                if stop.is_set():
                    return False
                if not broken:
                    return True
                started = set(os.listdir(marks))
                suspects = [it for it in left if it[0] in started]
                remaining = [it for it in left if it[0] not in started]
                for item in suspects:
                    self._alone(fn, item, on_done, stop, marks)
                    if stop.is_set():
                        return False
            return True
        finally:
            shutil.rmtree(marks, ignore_errors=True)

    def close(self) -> None:
        pass


# --- Dask ------------------------------------------------------------------------------------


def _check_address(address: str) -> None:
    scheme, sep, rest = address.partition("://")
    if not sep or scheme not in ("tcp", "tls", "ws", "wss", "inproc", "ucx") or not rest:
        raise ConfigError(f"--scheduler {address!r} is not a Dask scheduler address: expected "
                          f"tcp://host:port")
    if scheme in ("tcp", "tls", "ws", "wss"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--scheduler {address!r}: expected {scheme}://host:port with a "
                              f"port in 1-65535")


class DaskExecutor:
    """Runs items on Dask distributed: a scheduler at ``address`` or a ``LocalCluster`` of
    ``local_workers`` single-threaded worker processes started here.

    The scheduler is contacted here, so an unreachable address fails before any run.
    """

    name = "dask"

    def __init__(self, address: str | None = None, *, local_workers: int | None = None,
                 timeout_s: float = 10.0) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - an extra of the package
            raise ConfigError(f"Dask distributed is not installed ({exc}): "
                              f"pip install 'slipctl[experiments]'") from None
        self._cluster: Any = None
        if (address is None) == (local_workers is None):
            raise ConfigError("give either a scheduler address or a number of local workers")
        if local_workers is not None:
            if local_workers < 1:
                raise ConfigError(f"--local-cluster {local_workers} must be at least 1")
            # Worker processes started now inherit an ignored SIGINT: a Ctrl-C in the terminal
            # reaches the whole process group, and the batch decides what it means.
            if threading.current_thread() is threading.main_thread():
                old = signal.signal(signal.SIGINT, signal.SIG_IGN)
            else:
                old = None
            try:
                self._cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1,
                                             processes=True, dashboard_address=":0",
                                             silence_logs=logging.ERROR)
            finally:
                if old is not None:
                    signal.signal(signal.SIGINT, old)
            self._client = Client(self._cluster)
            self.address = self._cluster.scheduler_address
        else:
            assert address is not None
            _check_address(address)
            if not (math.isfinite(timeout_s) and timeout_s > 0):
                raise ConfigError(f"--connect-timeout {timeout_s:g} s must be positive and finite")
            try:
                self._client = Client(address, timeout=f"{timeout_s}s")
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"cannot reach the Dask scheduler at {address}: "
                                  f"{exc}") from None
            self.address = address
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))

    @property
    def client(self) -> Any:
        return self._client

    def run(self, fn: Callable[[Any], Any], items: Sequence[Item], on_done: OnDone,
            stop: threading.Event) -> bool:
        from distributed import as_completed

        token = uuid.uuid4().hex[:8]
        futures = {self._client.submit(fn, arg, key=f"slipctl-run-{key}-{token}", pure=False):
                   key for key, arg in items}
        ac = as_completed(list(futures), with_results=False)
        try:
            while not ac.is_empty():
                if stop.is_set():
                    return False
                batch = ac.next_batch(block=False) if ac.has_ready() else []
                if not batch:
                    time.sleep(_POLL_S)
                    continue
                for fut in batch:
                    key = futures[fut]
                    if fut.status == "finished":
                        on_done(key, True, fut.result())
                    else:
                        exc = fut.exception()
                        tb = fut.traceback()
                        text = "".join(traceback.format_exception(type(exc), exc, tb)) \
                            if exc is not None else f"run {fut.status}\n"
                        on_done(key, False, text)
            return True
        finally:
            left = [f for f in futures if not f.done()]
            if left:
                self._client.cancel(left)

    def close(self) -> None:
        """Disconnect; a cluster started here is shut down (its busy workers are killed by
        their nannies after a few seconds)."""
        try:
            self._client.close()
        except (OSError, TimeoutError):
            pass
        finally:
            if self._cluster is not None:
                try:
                    self._cluster.close()
                except (OSError, TimeoutError):
                    pass


def make_executor(workers: int = 1, *, scheduler: str | None = None,
                  local_cluster: int | None = None, timeout_s: float = 10.0) -> Executor:
    """The executor a command line asks for: Dask when a scheduler address or a local-cluster
    size is given, else a process pool of ``workers`` (in this process when ``workers`` is 1)."""
    if scheduler is not None and local_cluster is not None:
        raise ConfigError("give --scheduler or --local-cluster, not both")
    if scheduler is not None or local_cluster is not None:
        return DaskExecutor(scheduler, local_workers=local_cluster, timeout_s=timeout_s)
    if workers < 1:
        raise ConfigError(f"--workers {workers} must be at least 1")
    return SerialExecutor() if workers == 1 else LocalPoolExecutor(workers)
