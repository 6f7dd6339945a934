"""Where a grid's runs execute: a local spawn-context process pool (each worker pinned to its
own cores, :func:`cpu_slots`) or Ray tasks on a cluster. Both run
:func:`sorl.experiments.worker.execute_run`, one run per fresh process."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import signal
import socket
import time
from typing import Any

from sorl.errors import SorlError


class RayError(SorlError):
    """Ray is missing or the cluster address does not answer."""


class Backend:
    """Where tasks run: ``submit`` returns a handle, ``wait`` returns the finished handles."""

    def submit(self, task: dict[str, Any]) -> Any:
        raise NotImplementedError

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        raise NotImplementedError

    def result(self, handle: Any) -> dict[str, Any]:
        raise NotImplementedError

    def close(self, cancel: bool = False) -> None:
        pass

    def stop_workers(self, wait_s: float) -> list[int]:
        """Stop the processes training runs (each checkpoints and exits), waiting up to
        ``wait_s`` seconds for them; the pids of those killed after it (none: all stopped)."""
        return []


class Broken(Exception):
    """The process pool lost a worker: every task in flight failed with it."""


class LocalBackend(Backend):
    """A spawn-context process pool; each worker process runs one run and exits (isolation:
    a run's JAX state or TORCS cannot leak into the next)."""

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = self._new()

    def _new(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                      max_tasks_per_child=1)

    def submit(self, task: dict[str, Any]) -> Any:
        from sorl.experiments.worker import execute_run

        # this pool's workers take SIGTERM as Ctrl-C (a Ray worker is left to Ray's signals)
        task = {**task, "sigterm": True}
        try:
            return self._pool.submit(execute_run, task)
        except cf.process.BrokenProcessPool:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new()
            return self._pool.submit(execute_run, task)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        try:
            return handle.result()
        except cf.process.BrokenProcessPool as e:
            raise Broken(str(e) or "a worker process died") from None

    def close(self, cancel: bool = False) -> None:
        self._pool.shutdown(wait=True, cancel_futures=cancel)

    def stop_workers(self, wait_s: float) -> list[int]:
        # The executor keeps its worker processes in a private dict: no public way to signal.
        # Every stop is forwarded, also Ctrl-C's (a worker of a background job, or one sent
        # kill -INT, never saw it); a worker that got it from the terminal ignores the copy.
        from sorl.interrupt import STOP_SIGNAL

        procs = [p for p in list(getattr(self._pool, "_processes", {}).values())
                 if p.pid is not None]  # fmt: skip
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):  # exited already
                os.kill(proc.pid, STOP_SIGNAL)
        deadline = time.monotonic() + wait_s
        for proc in procs:
            proc.join(max(0.0, deadline - time.monotonic()))
        killed = [p.pid for p in procs if p.is_alive()]
        for pid in killed:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        return killed


def cpu_slots(workers: int) -> list[list[int] | None]:
    """The cores of each of ``workers`` local worker slots: this process's cores split evenly
    (worker i gets every workers-th core from i), so that runs do not contend for cores — XLA
    sizes its thread pool to the cores it may use. No pinning (None) when there are more workers
    than cores, or for a single worker."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if workers < 2 or workers > len(cores):
        return [None] * workers
    return [cores[i::workers] for i in range(workers)]


def _probe(address: str, timeout: float = 3.0) -> None:
    """Fail fast (one line) when ``host:port`` does not accept a TCP connection."""
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise RayError(f"--ray: expected HOST:PORT, auto or local, got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as e:
        raise RayError(f"--ray {address}: no Ray cluster answers there ({e.strerror or e}); "
                       "start one (ray start --head) or check the address") from None


class RayBackend(Backend):
    """The same runs as Ray tasks (one CPU each) on an existing cluster, or a private local
    instance for ``local``. Workers must import sorl (same environment)."""

    def __init__(self, address: str, workers: int):
        try:
            import ray
        except ImportError:
            raise RayError("--ray needs Ray: pip install 'sorl[ray]' (ray[default])") from None
        self.ray = ray
        self._owned = False
        kw: dict[str, Any] = {"log_to_driver": False, "ignore_reinit_error": True,
                              "include_dashboard": False}
        try:
            if address == "local":
                ray.init(num_cpus=workers, _node_ip_address="127.0.0.1", **kw)
                self._owned = True
            else:
                if address != "auto":
                    _probe(address)
                ray.init(address=address, **kw)
        except RayError:
            raise
        except Exception as e:  # ConnectionError, RuntimeError from ray.init
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise RayError(f"--ray {address}: cannot connect ({msg})") from None
        from sorl.experiments.worker import execute_run

        # max_calls=1: a fresh worker process per run, as in the local pool.
        self._remote = ray.remote(num_cpus=1, max_retries=0, max_calls=1)(execute_run)

    def submit(self, task: dict[str, Any]) -> Any:
        return self._remote.remote(task)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        return self.ray.get(handle)

    def close(self, cancel: bool = False) -> None:
        # an owned local instance is shut down; a cluster keeps running (this driver leaves it)
        self.ray.shutdown()
