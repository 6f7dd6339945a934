"""Where a grid's runs execute: a local spawn-context process pool (each worker pinned to its
own cores, :func:`sorl.experiments.run.cores.cpu_slots`) or Ray tasks on a cluster (each pinned to
a free core of its machine, :func:`sorl.experiments.run.cores.claim_core`). Both run
:func:`sorl.experiments.run.worker.execute_run`, one run per fresh process."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path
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

    def stop_workers(self, handles: list[Any], wait_s: float) -> list[str]:
        """Stop the runs of ``handles`` (each checkpoints and exits), waiting up to ``wait_s``
        seconds for them; what was killed after it, as "worker PID" or "task ID" (none: all
        stopped)."""
        return []

    def messages(self) -> list[dict[str, Any]]:
        """What the runs reported since the last call (Ray: where each attempt runs, files of
        a node without the results dir); none for local workers, which write the dir."""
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
                                      max_tasks_per_child=1, initializer=_idle_worker)

    def submit(self, task: dict[str, Any]) -> Any:
        from sorl.experiments.run.worker import execute_run

        task = {**task, "sigterm": True}  # checkpoint on SIGTERM and on the forwarded stop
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

    def stop_workers(self, handles: list[Any], wait_s: float) -> list[str]:
        # Every stop is forwarded, also Ctrl-C's (a worker of a background job, or one sent
        # kill -INT, never saw it); a worker that got it from the terminal ignores the copy.
        # Waited for: the runs of ``handles`` to return, and each worker that was told to exit.
        from sorl.interrupt import STOP_SIGNAL

        told: dict[int, Any] = {}  # pid: the pool's Process, sent the stop
        deadline = time.monotonic() + wait_s
        while True:
            # The executor keeps its processes in a private dict (no public way to signal),
            # and adds one as a run's worker exits: read it again each time.
            for proc in list((getattr(self._pool, "_processes", None) or {}).values()):
                # only a process that runs a run handles the stop: the default action would end
                # one still starting (that a queued run is about to go to) abruptly, and the
                # pool would call itself broken and SIGTERM the workers writing checkpoints
                if (proc.pid is None or proc.pid in told or _exited(proc)
                        or not _handles(proc.pid, STOP_SIGNAL)):
                    continue
                with contextlib.suppress(ProcessLookupError):  # exited since
                    os.kill(proc.pid, STOP_SIGNAL)
                told[proc.pid] = proc
            left = [p for p in told.values() if not _exited(p)]
            returned = all(h.done() for h in handles)
            t = deadline - time.monotonic()
            if (returned and not left) or t <= 0:
                break
            if left:
                mpc.wait([p.sentinel for p in left], timeout=min(t, 0.1))
            else:
                time.sleep(min(t, 0.1))
        if not returned:  # a run that never took the stop: its process was never told
            left += [p for p in list((getattr(self._pool, "_processes", None) or {}).values())
                     if p.pid is not None and p.pid not in told and not _exited(p)]
        killed = [p.pid for p in left if not _exited(p)]
        for pid in killed:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        return [f"worker {pid}" for pid in killed]


def _exited(proc: Any) -> bool:
    """Whether the pool's process ``proc`` has exited: its sentinel (a pipe that only the
    process holds open) reads end of file.

    Not ``Process.join()`` or ``is_alive()``: the pool's own thread joins each worker as the
    worker sends its last result (``max_tasks_per_child=1``), and when that thread's waitpid
    reaps the worker first, the one in this thread fails with ECHILD, which multiprocessing's
    ``Popen.poll`` takes for "still running": ``join(180)`` returned at once, ``is_alive()``
    said True of a worker that had just exited by itself after its checkpoint, and the grid
    logged "killed worker ...: it did not stop within 180 s" a second after the stop."""
    return bool(mpc.wait([proc.sentinel], timeout=0))


#: Whether ``/proc/PID/status`` tells a process's signal handlers (Linux).
_PROC_STATUS = Path("/proc/self/status").exists()


def _handles(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (``SigCgt`` of ``/proc/PID/status``);
    True where that cannot be read (not Linux)."""
    if not _PROC_STATUS:
        return True
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False  # exited
    except OSError:
        return True
    for line in status.splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return True


def _idle_worker() -> None:
    """Each pool process's start: a terminal's Ctrl-C that reaches it before it runs a run (an
    idle replacement, started as a run's worker exits) is ignored: there is nothing to
    checkpoint, and the grid's end shuts the pool down. Python's default would end it abruptly,
    and the pool would call itself broken and SIGTERM the workers writing their checkpoints.
    :func:`~sorl.experiments.run.worker.execute_run` installs the stop handlers of a run."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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


#: The share of a node's ``torcs`` resource one TORCS run takes: any node that declares the
#: resource (``ray start --resources='{"torcs": 1}'``) takes TORCS runs, as many as its CPUs.
TORCS_SHARE = 0.001

#: How long the driver waits for every node to answer its version check (a busy node starts
#: a worker process in seconds to a minute).
PROBE_S = 120.0


def needs_torcs(config: dict[str, Any]) -> bool:
    """Whether a run of ``config`` drives TORCS (and may only go to a node that has it)."""
    return "Torcs" in str(config.get("env", ""))


def node_facts() -> dict[str, Any]:
    """What the driver checks of a Ray node before its first run: host, sorl's content hash,
    and whether TORCS is ready there."""
    import platform

    from sorl.envs.torcs.launcher import problems
    from sorl.experiments.run.facts import code_hash

    return {"host": platform.node(), "code": code_hash(), "torcs": not problems()}


class Inbox:
    """A Ray actor on the driver's node: the runs' reports (an attempt's node, a remote run's
    files) wait there until the grid loop takes them."""

    def __init__(self) -> None:
        self._msgs: list[dict[str, Any]] = []

    def put(self, msg: dict[str, Any]) -> None:
        self._msgs.append(msg)

    def take(self) -> list[dict[str, Any]]:
        msgs, self._msgs = self._msgs, []
        return msgs


def _local_head(cpus: int, resources: dict[str, float], wait_s: float = PROBE_S,
                ) -> tuple[Any, str]:  # fmt: skip
    """A private Ray head for ``--ray local`` (``ray start --head --block``) in a session of
    its own, and its address. Not ``ray.init()``'s own instance: its GCS and raylet would be in
    the driver's process group, and a terminal's Ctrl-C, which goes to the whole group, would
    kill them and the runs with them before the driver had stopped the runs with their
    checkpoints."""
    import json
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    log = tempfile.TemporaryFile()  # noqa: SIM115 -- the head writes it as long as it runs
    cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block",
           f"--port={port}", "--node-ip-address=127.0.0.1", f"--num-cpus={cpus}",
           f"--resources={json.dumps(resources)}", "--include-dashboard=false",
           "--disable-usage-stats"]
    # token authentication (Ray's default for `ray start` since 2.5x) is for clusters that
    # others can reach; this head listens on loopback for this driver only
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    head = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, env=env)
    address, deadline = f"127.0.0.1:{port}", time.monotonic() + wait_s
    while True:
        if head.poll() is not None:
            log.seek(0)
            lines = [ln for ln in log.read().decode(errors="replace").splitlines() if ln.strip()]
            why = lines[-1] if lines else f"exit status {head.returncode}"
            raise RayError(f"--ray local: ray start exited ({why})")
        try:
            _probe(address, timeout=1.0)
            return head, address
        except RayError:
            if time.monotonic() > deadline:
                _stop_head(head)
                raise RayError(f"--ray local: the Ray head did not answer within {wait_s:.0f} s "
                               "(a machine too busy to start Ray?)") from None
            time.sleep(0.5)


def _stop_head(head: Any) -> None:
    """End a :func:`_local_head` (SIGTERM: it stops its Ray processes), killing it after 60 s."""
    import subprocess

    head.terminate()
    try:
        head.wait(60)
    except subprocess.TimeoutExpired:
        head.kill()
        head.wait()


def _connect(ray: Any, address: str, kw: dict[str, Any], wait_s: float = PROBE_S) -> None:
    """``ray.init(address)``, again until ``wait_s`` while a new head's raylet registers."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            ray.init(address=address, **kw)
            return
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(1.0)


class RayBackend(Backend):
    """The same runs as Ray tasks (one CPU each, pinned to a free core of their node) on an
    existing cluster, or on a private local instance for ``local``. Every node must run the
    driver's sorl (checked first); TORCS runs go only to nodes with the ``torcs`` resource.
    ``workers`` None: the cluster's CPUs."""

    def __init__(self, address: str, workers: int | None, torcs: bool = False):
        try:
            import ray
        except ImportError:
            raise RayError("--ray needs Ray: pip install 'sorl[ray]'") from None
        self.ray = ray
        # WARNING: Ray's INFO lines ("Connecting to existing Ray cluster ...") would surround
        # sorl's one-line errors and the grid's log
        kw: dict[str, Any] = {"log_to_driver": False, "ignore_reinit_error": True,
                              "include_dashboard": False, "logging_level": logging.WARNING}
        # ray.init installs its own SIGTERM handler (it exits at once): keep sorl's, so that a
        # SIGTERM stops the grid as Ctrl-C does, with checkpoints and the resume line
        saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        self._head: Any = None
        try:
            if address == "local":
                from sorl.envs.torcs.launcher import problems

                n = workers or os.cpu_count() or 1
                self._head, at = _local_head(n, {} if problems() else {"torcs": 1.0})
                _connect(ray, at, kw)
            else:
                if address != "auto":
                    _probe(address)
                ray.init(address=address, **kw)
        except BaseException as e:
            if self._head is not None:
                _stop_head(self._head)
            if isinstance(e, RayError) or not isinstance(e, Exception):
                raise
            # ConnectionError, RuntimeError from ray.init
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise RayError(f"--ray {address}: cannot connect ({msg})") from None
        finally:
            if threading.current_thread() is threading.main_thread():  # else: not settable
                for sig, handler in saved.items():
                    if handler is not None:
                        signal.signal(sig, handler)
        try:
            self._check(address, torcs)
        except BaseException:
            self.close()
            raise
        total = ray.cluster_resources()
        self.workers = workers or max(1, int(total.get("CPU", 1)))
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        from sorl.experiments.run.worker import execute_run

        here = ray.get_runtime_context().get_node_id()
        self.inbox = ray.remote(num_cpus=0)(Inbox).options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote()
        # max_calls=1: a fresh worker process per run, as in the local pool; no Ray retries:
        # the grid loop retries a run itself, from its checkpoint
        self._remote = ray.remote(num_cpus=1, max_retries=0, max_calls=1)(execute_run)

    def _check(self, address: str, torcs: bool) -> None:
        """Refuse a cluster with a node that runs another sorl, or without a TORCS node for a
        grid with TORCS runs (one line each)."""
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        from sorl.experiments.run.facts import code_hash

        ray = self.ray
        self.code = code_hash()
        facts = ray.remote(num_cpus=0)(node_facts)
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        refs = [facts.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
            n["NodeID"], soft=False)).remote() for n in nodes]
        try:
            got = ray.get(refs, timeout=PROBE_S)
        except ray.exceptions.GetTimeoutError:
            raise RayError(f"--ray {address}: not every node answered the version check in "
                           f"{PROBE_S:.0f} s; check the cluster (ray status)") from None
        for f in got:
            if f["code"] != self.code:
                raise RayError(f"--ray {address}: node {f['host']} runs sorl {f['code']}, this "
                               f"driver sorl {self.code} (content hashes): install this sorl "
                               "on every node, then restart its Ray (ray stop; ray start ...)")
        self.nodes = got
        if torcs and not ray.cluster_resources().get("torcs"):
            raise RayError(f"--ray {address}: the grid has TORCS runs and no node offers the "
                           "`torcs` resource: start the nodes that have TORCS with ray start "
                           "... --resources='{\"torcs\": 1}' (--ray local adds it where TORCS "
                           "is ready: sorl torcs check)")

    def submit(self, task: dict[str, Any]) -> Any:
        opts: dict[str, Any] = {}
        if needs_torcs(task["config"]):
            opts["resources"] = {"torcs": TORCS_SHARE}
        task = {**task, "sigterm": True, "claim_core": True, "code": self.code,
                "inbox": self.inbox, "seed": self._seed(Path(task["run_dir"]))}
        return self._remote.options(**opts).remote(task)

    def _seed(self, run_dir: Path) -> Any:
        """The run's files on the driver (a retry resumes from its checkpoint), in the object
        store for a node that cannot see them; None for a run without a checkpoint."""
        from sorl.experiments.run.worker import run_files

        if not (run_dir / "checkpoints" / "latest.pkl").exists():
            return None
        return self.ray.put({f: (run_dir / f).read_bytes() for f in run_files(run_dir)})

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        return self.ray.get(handle)

    def messages(self) -> list[dict[str, Any]]:
        return self.ray.get(self.inbox.take.remote(), timeout=60)

    def stop_workers(self, handles: list[Any], wait_s: float) -> list[str]:
        # ray.cancel raises KeyboardInterrupt in the task (through its SIGINT handler, which
        # defers it out of a training step): it checkpoints and ends, as a local worker does
        if not handles:
            return []
        for h in handles:
            self.ray.cancel(h)
        _, left = self.ray.wait(handles, num_returns=len(handles), timeout=wait_s)
        for h in left:
            self.ray.cancel(h, force=True)
        return [f"task {h.task_id().hex()[:16]}" for h in left]

    def close(self, cancel: bool = False) -> None:
        # an owned local instance is shut down; a cluster keeps running (this driver leaves it)
        self.ray.shutdown()
        if self._head is not None:
            _stop_head(self._head)
            self._head = None
