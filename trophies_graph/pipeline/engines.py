"""Where a batch's tasks run: a local process pool or Dask distributed.

Both engines take task dicts (:mod:`trophies_graph.pipeline.task`), call
:func:`~trophies_graph.pipeline.task.run_task` on a worker process, and hand each result to
``on_result`` in the calling thread, with ``retries`` set (how often the take was started again
because its worker died). A take whose worker dies is started again on another worker up to
:data:`MAX_RETRIES` times (Dask: its own ``distributed.scheduler.allowed-failures``, 3 by default),
then recorded as failed; a take over ``timeout`` seconds is stopped (its worker killed and
replaced) and recorded as failed. Other takes go on in both cases.

- :class:`LocalPool` — N ``spawn`` processes, one take at a time each, one thread each
  (:data:`~trophies_graph.pipeline.task.THREAD_ENV`); the numba cache is the installation's
  (``NUMBA_CACHE_DIR`` when set), shared by every worker.
- :class:`DaskEngine` — ``scheduler="tcp://HOST:PORT"`` submits to a running cluster,
  ``local_workers=N`` starts a ``LocalCluster`` of N single-threaded worker processes (optional
  extra ``cluster``). Tasks carry paths, so workers must see the takes at the same paths.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import signal
import socket
import time
from collections import Counter, deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Callable

from trophies_graph.errors import InputError, TrophiesGraphError, import_optional
from trophies_graph.pipeline import task as T

#: restarts of a take whose worker died before it is recorded as failed (as Dask's default)
MAX_RETRIES = 3
#: how long a worker may take to start (import the solver) before the pool gives up
STARTUP_TIMEOUT_S = 300.0

OnResult = Callable[[dict], None]


class EngineError(TrophiesGraphError):
    """An engine cannot run at all (workers do not start, the scheduler does not answer)."""


def _timeout_error(timeout: float) -> str:
    return f"timeout: still running after {timeout:g} s (--timeout); its worker was stopped"


def _died_error(n: int, how: str) -> str:
    return f"worker process died {n} times while running this take (last: {how}); gave up"


def _exit_description(code: int | None) -> str:
    if code is None:
        return "unknown exit"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


@contextlib.contextmanager
def worker_environment(extra: dict | None = None):
    """``os.environ`` with :data:`THREAD_ENV` (and ``extra``) while worker processes start."""
    env = {**T.THREAD_ENV, **(extra or {})}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# ====================================================================== local pool
def _pool_worker(conn) -> None:
    """A pool worker: import the solver, then run the tasks it is sent until it gets None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        T.preload()
    except BaseException:  # noqa: BLE001 - reported to the parent, which stops the batch
        import traceback

        conn.send(("fatal", traceback.format_exc()))
        return
    conn.send(("ready", os.getpid()))
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        conn.send(("start", task["index"], time.time()))
        conn.send(("result", task["index"], T.run_task(task)))


@dataclass
class _Slot:
    proc: mp.Process
    conn: object
    index: int | None = None
    started: float | None = None   # monotonic time the worker said it started the take
    ready: bool = False
    born: float = 0.0


class LocalPool:
    """``workers`` spawn processes on this machine (see the module docstring)."""

    name = "pool"

    def __init__(self, workers: int, max_retries: int = MAX_RETRIES):
        if not isinstance(workers, int) or workers < 1:
            raise InputError(f"--jobs: need a whole number ≥ 1, got {workers!r}")
        self.workers = workers
        self.max_retries = max_retries
        self.startup_s = None
        self._ctx = mp.get_context("spawn")
        self._slots: list[_Slot] = []  # workers stay up between runs until close()

    def describe(self) -> dict:
        return {"name": self.name, "workers": self.workers, "scheduler": None, "startup_s": self.startup_s}

    def _start(self) -> _Slot:
        parent, child = self._ctx.Pipe()
        with worker_environment():
            proc = self._ctx.Process(target=_pool_worker, args=(child,), daemon=True, name="trophies-graph-batch")
            proc.start()
        child.close()
        return _Slot(proc, parent, born=time.monotonic())

    @staticmethod
    def _stop(slot: _Slot, kill: bool = False) -> None:
        if kill and slot.proc.is_alive():
            slot.proc.kill()
        slot.proc.join(5)
        if slot.proc.is_alive():
            slot.proc.kill()
            slot.proc.join(5)
        slot.conn.close()

    def run(self, tasks: list[dict], on_result: OnResult, timeout: float | None = None) -> None:
        if not tasks:
            return
        t0 = time.monotonic()
        pending = deque(range(len(tasks)))
        deaths: Counter = Counter()
        startup_failures = 0
        slots = self._slots
        self.startup_s = 0.0 if any(s.ready for s in slots) else None
        while len(slots) < min(self.workers, len(tasks)):
            slots.append(self._start())
        busy = lambda: any(s.index is not None for s in slots)  # noqa: E731
        ok = False
        try:
            while pending or busy():
                for s in slots:
                    if s.ready and s.index is None and pending:
                        s.index = pending.popleft()
                        s.started = None
                        s.conn.send(tasks[s.index])
                nap = 0.2
                if timeout is not None:  # wake up at the next deadline
                    starts = [s.started for s in slots if s.started is not None]
                    if starts:
                        nap = min(nap, max(0.0, min(starts) + timeout - time.monotonic()) + 0.005)
                ready = wait([s.conn for s in slots] + [s.proc.sentinel for s in slots], timeout=nap)
                for s in list(slots):
                    dead = s.proc.sentinel in ready
                    if s.conn in ready:
                        try:
                            while s.conn.poll():
                                msg = s.conn.recv()
                                if msg[0] == "ready":
                                    s.ready = True
                                    if self.startup_s is None:
                                        self.startup_s = time.monotonic() - t0
                                elif msg[0] == "start":
                                    s.started = time.monotonic()
                                elif msg[0] == "result":
                                    res = msg[2]
                                    res["retries"] = deaths[msg[1]]
                                    s.index, s.started = None, None
                                    on_result(res)
                                elif msg[0] == "fatal":
                                    raise EngineError(f"a batch worker could not start:\n{msg[1]}")
                        except (EOFError, OSError):
                            dead = True
                    if not dead and not s.ready and time.monotonic() - s.born > STARTUP_TIMEOUT_S:
                        raise EngineError(f"a batch worker did not start within {STARTUP_TIMEOUT_S:g} s")
                    if dead or not s.proc.is_alive():
                        s.proc.join(1)
                        how = _exit_description(s.proc.exitcode)
                        idx = s.index
                        self._stop(s)
                        slots.remove(s)
                        if idx is not None:
                            deaths[idx] += 1
                            if deaths[idx] > self.max_retries:
                                on_result(_failed(tasks[idx], _died_error(deaths[idx], how), deaths[idx] - 1))
                            else:
                                pending.appendleft(idx)
                        elif not s.ready:
                            startup_failures += 1
                            if startup_failures >= 3:
                                raise EngineError(
                                    f"batch workers keep dying while starting ({how}); a Python script that "
                                    "calls run_batch needs the `if __name__ == \"__main__\":` guard "
                                    "(workers are spawned and import the script)")
                        if pending or busy():
                            slots.append(self._start())
                if timeout is not None:
                    now = time.monotonic()
                    for s in list(slots):
                        if s.index is not None and s.started is not None and now - s.started > timeout:
                            idx = s.index
                            self._stop(s, kill=True)
                            slots.remove(s)
                            on_result(_failed(tasks[idx], _timeout_error(timeout), deaths[idx], wall=now - s.started))
                            if pending or busy():
                                slots.append(self._start())
            ok = True
        finally:
            if not ok:  # an error or Ctrl-C: no worker outlives the run
                self.close(kill=True)

    def close(self, kill: bool = False) -> None:
        """Stop the workers (``kill``: at once, without letting them finish)."""
        slots, self._slots = self._slots, []
        for s in slots:
            with contextlib.suppress(OSError, ValueError):
                s.conn.send(None)
        for s in slots:
            self._stop(s, kill=kill or not s.ready or s.index is not None)


def _failed(task: dict, error: str, retries: int, wall: float | None = None) -> dict:
    return {"index": task["index"], "status": "failed", "error": error, "retries": retries,
            "wall_s": wall, "people": None, "frames": None, "reproj_median_px": None, "metrics": None}


# ====================================================================== Dask
def _distributed():
    return import_optional("distributed", "cluster", "--scheduler / --dask-local (Dask distributed)")


def _kill_process(pid: int) -> None:
    """SIGKILL ``pid`` (run in a Dask nanny on its worker's host: the nanny then restarts it)."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def _one_worker_per_host(client) -> list[str]:
    hosts = {}
    for addr, info in client.scheduler_info()["workers"].items():
        hosts.setdefault(info.get("host"), addr)
    return list(hosts.values())


class DaskEngine:
    """Dask distributed: a running scheduler, or a ``LocalCluster`` started here."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, local_workers: int | None = None,
                 connect_timeout: float = 5.0):
        if (scheduler is None) == (local_workers is None):
            raise InputError("DaskEngine: give a scheduler address or a number of local workers")
        if local_workers is not None and (not isinstance(local_workers, int) or local_workers < 1):
            raise InputError(f"--dask-local: need a whole number ≥ 1, got {local_workers!r}")
        if scheduler is not None and not (isinstance(scheduler, str) and "://" in scheduler):
            raise InputError(f"--scheduler: expected an address like tcp://HOST:PORT, got {scheduler!r}")
        self.scheduler = scheduler
        self.local_workers = local_workers
        self.connect_timeout = connect_timeout
        self.client = None
        self.cluster = None
        self.startup_s = None
        _distributed()  # the error names the extra before anything starts

    @property
    def workers(self) -> int | None:
        if self.client is None:
            return self.local_workers
        return len(self.client.scheduler_info()["workers"])

    def describe(self) -> dict:
        return {"name": self.name, "workers": self.workers, "local": self.local_workers is not None,
                "scheduler": self.scheduler if self.cluster is None else self.cluster.scheduler_address,
                "startup_s": self.startup_s}

    def start(self) -> None:
        """Connect (or start the LocalCluster) and import the solver on every worker."""
        if self.client is not None:
            return
        distributed = _distributed()
        t0 = time.monotonic()
        if self.scheduler is not None:
            self._probe()
            try:
                self.client = distributed.Client(self.scheduler, timeout=self.connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--scheduler {self.scheduler}: no Dask scheduler answered within "
                                 f"{self.connect_timeout:g} s ({type(exc).__name__}: {exc}); nothing was started") from None
        else:
            import dask

            # no statistical profiler / GIL monitor in the workers: nobody looks at a dashboard
            # here, and they take CPU time from every take
            quiet = {"distributed.worker.profile.enabled": False,
                     "distributed.admin.system-monitor.gil.enabled": False}
            with worker_environment(), dask.config.set(quiet):
                self.cluster = distributed.LocalCluster(
                    n_workers=self.local_workers, threads_per_worker=1, processes=True,
                    dashboard_address=None, silence_logs=logging.ERROR, env=dict(T.THREAD_ENV))
            self.client = distributed.Client(self.cluster)
        self.client.run(T.preload)  # workers that join later import on their first take
        self.startup_s = time.monotonic() - t0

    def _probe(self) -> None:
        """Ask the scheduler who it is, within ``connect_timeout``: a port where nothing listens,
        or something that listens but does not answer (``Client`` itself would wait for ever),
        or a server that is not a Dask scheduler, is a clear error before anything starts."""
        import asyncio

        from distributed.core import rpc

        async def identity():
            r = rpc(self.scheduler)
            try:
                return await r.identity()
            finally:
                await r.close_rpc()

        async def bounded():
            return await asyncio.wait_for(identity(), self.connect_timeout)

        def fail(why: str):
            raise InputError(f"--scheduler {self.scheduler}: no Dask scheduler answered ({why}); "
                             "nothing was started")

        scheme, _, rest = self.scheduler.partition("://")
        host, _, port = rest.rpartition(":")
        if scheme in ("tcp", "tls") and port.isdigit():  # nothing listening: say so at once
            try:
                socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)),
                                         timeout=self.connect_timeout).close()
            except OSError as exc:
                fail(f"{type(exc).__name__}: {exc}")
        try:  # in a thread of its own: the caller may be inside an event loop (a notebook)
            with ThreadPoolExecutor(1) as pool:
                info = pool.submit(asyncio.run, bounded()).result()
        except (asyncio.TimeoutError, TimeoutError):
            fail(f"no reply within {self.connect_timeout:g} s")
        except (OSError, ValueError, TypeError) as exc:
            fail(f"{type(exc).__name__}: {exc}")
        if not isinstance(info, dict) or info.get("type") != "Scheduler":
            fail(f"the server there is not a Dask scheduler: {str(info)[:80]}")

    def run_once_per_host(self, fn) -> None:
        """``fn()`` on one worker of each host (e.g. build a per-machine cache before the takes)."""
        self.start()
        self.client.run(fn, workers=_one_worker_per_host(self.client))

    def run(self, tasks: list[dict], on_result: OnResult, timeout: float | None = None) -> None:
        if not tasks:
            return
        distributed = _distributed()
        self.start()
        client = self.client
        futures = {}
        for t in tasks:
            f = client.submit(T.run_task, t, key=f"take-{t['index']}-{t['run_id']}", pure=False)
            futures[f] = t
        by_key = {f.key: f for f in futures}
        ac = distributed.as_completed(list(futures))
        reported: set[int] = set()
        try:
            while len(reported) < len(tasks):
                if self.client.status not in ("running", "connecting"):
                    raise EngineError(f"lost the Dask scheduler at {self.describe()['scheduler']} "
                                      f"(client {self.client.status})")
                for f in ac.next_batch(block=False) if ac.has_ready() else []:
                    t = futures.pop(f, None)
                    by_key.pop(f.key, None)
                    if t is not None and t["index"] not in reported:
                        reported.add(t["index"])
                        on_result(self._result(f, t))
                    f.release()  # a result held on a worker that dies later is not computed again
                if timeout is not None:
                    self._check_timeouts(by_key, futures, reported, timeout, on_result)
                if not ac.has_ready():
                    time.sleep(0.05)
        finally:
            for f in futures:
                if not f.done():
                    f.cancel()

    @staticmethod
    def _result(future, task: dict) -> dict:
        markers = T.attempt_markers(task["out"], task["run_id"])
        if future.status == "finished":
            res = future.result()
            res["retries"] = max(res.get("attempt", 1), len(markers)) - 1
            return res
        if future.status == "cancelled":
            return _failed(task, "cancelled", max(len(markers) - 1, 0))
        exc = future.exception()
        name = type(exc).__name__
        if name == "KilledWorker":
            return _failed(task, _died_error(max(len(markers), 1), f"Dask KilledWorker: {exc}"),
                           max(len(markers) - 1, 0))
        return _failed(task, f"{name}: {exc}", max(len(markers) - 1, 0))

    def _check_timeouts(self, by_key, futures, reported, timeout, on_result) -> None:
        now = time.time()
        for worker, keys in self.client.processing().items():
            for key in keys:
                f = by_key.get(key)
                if f is None or f.done():
                    continue
                t = futures[f]
                markers = [m for m in T.attempt_markers(t["out"], t["run_id"]) if m.get("worker") == worker]
                if not markers or now - markers[-1]["start"] <= timeout:
                    continue
                f.cancel()
                error = _timeout_error(timeout)
                try:  # the worker's own event loop waits for the GIL the solver holds: its nanny kills it
                    self.client.run(_kill_process, markers[-1]["pid"], workers=[worker], nanny=True)
                except Exception as exc:  # noqa: BLE001 - a worker without a nanny cannot be stopped from here
                    error = (f"timeout: still running after {timeout:g} s (--timeout); its result will be ignored "
                             f"(the worker could not be stopped: {type(exc).__name__}: {exc})")
                reported.add(t["index"])
                on_result(_failed(t, error, len(markers) - 1, wall=now - markers[-1]["start"]))

    def close(self) -> None:
        if self.client is not None:
            with contextlib.suppress(Exception):
                self.client.close()
        if self.cluster is not None:
            with contextlib.suppress(Exception):
                self.cluster.close()
        self.client = self.cluster = None
