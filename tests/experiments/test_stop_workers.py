"""How a stopped grid waits for its local workers (``LocalBackend.stop_workers``): by each
worker's sentinel, never by a waitpid of its own, since the process pool's thread joins every
worker as it exits (``max_tasks_per_child=1``) and reaps it first as often as not; and without
signalling a pool process that runs no run (the replacement the pool starts as a run's worker
exits), whose abrupt end would break the pool and SIGTERM the workers writing their
checkpoints. The processes here stand in for workers; a real TORCS grid's stop:
``tests/torcs/test_grid_stop.py``."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from sorl.experiments.run.backends import LocalBackend, _exited, _handles
from sorl.interrupt import STOP_SIGNAL


def _stoppable(marker: str, checkpoint_s: float) -> str:
    """A run's worker: takes the driver's stop as a run does, then "checkpoints" for
    ``checkpoint_s`` and returns (its process then exits by itself)."""
    from sorl import interrupt

    interrupt.sigterm_as_interrupt(sigint_even_if_ignored=True, forwarded=True)
    Path(marker + ".started").write_text(str(os.getpid()))
    try:
        while True:
            time.sleep(0.01)
    except KeyboardInterrupt:
        time.sleep(checkpoint_s)
        Path(marker + ".checkpoint").write_text("saved")
        raise


def _quick() -> int:
    return os.getpid()


def _until(cond: Any, seconds: float, what: str) -> None:
    end = time.monotonic() + seconds
    while not cond():
        assert time.monotonic() < end, f"no {what} within {seconds:.0f} s"
        time.sleep(0.02)


def _ignores(pid: int, sig: int) -> bool:
    """Whether process ``pid`` ignores ``sig`` (``SigIgn`` of ``/proc/PID/status``)."""
    line = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
                if ln.startswith("SigIgn:"))  # fmt: skip
    return bool(int(line.split()[1], 16) >> (sig - 1) & 1)


def _backend(procs: list[Any]) -> LocalBackend:
    """A LocalBackend whose pool holds ``procs`` (as the executor's private dict does)."""
    be = LocalBackend.__new__(LocalBackend)
    be.workers = len(procs)
    be._pool = SimpleNamespace(_processes={p.pid: p for p in procs})  # type: ignore[assignment]
    return be


def _worker(tmp_path: Path, checkpoint_s: float) -> tuple[Any, str]:
    marker = str(tmp_path / "w")
    proc = mp.get_context("spawn").Process(target=_stoppable, args=(marker, checkpoint_s))
    proc.start()
    _until(lambda: Path(marker + ".started").exists() and _handles(proc.pid, STOP_SIGNAL),
           60, "worker ready")  # fmt: skip
    return proc, marker


def test_a_worker_reaped_by_the_pools_thread_is_not_reported_killed(tmp_path: Path) -> None:
    """The report's case: the worker wrote its checkpoint and exited by itself, the pool's
    thread reaped it, and the stop said "killed worker ...: it did not stop within 180 s"
    a second after it began (Process.join and is_alive took ECHILD for "still running")."""
    proc, marker = _worker(tmp_path, 0.0)
    os.kill(proc.pid, STOP_SIGNAL)
    os.waitpid(proc.pid, 0)  # as the pool's thread does, unbeknown to this Process object
    assert Path(marker + ".checkpoint").exists()
    done: cf.Future[Any] = cf.Future()
    done.set_result({})
    t0 = time.monotonic()
    assert _backend([proc]).stop_workers([done], 30.0) == []
    assert time.monotonic() - t0 < 5


def test_the_stop_waits_for_a_worker_while_the_pools_thread_joins_it(tmp_path: Path) -> None:
    """The live order: the stop reaches the worker, which takes 2 s to checkpoint, while the
    pool's thread is joining it (p.join(), as the executor does after a worker's last result);
    the stop waits for its exit, whoever reaps it, and kills nothing."""
    proc, marker = _worker(tmp_path, 2.0)
    fut: cf.Future[Any] = cf.Future()

    def pool_thread() -> None:
        _until(lambda: Path(marker + ".checkpoint").exists(), 60, "checkpoint")
        fut.set_result({})  # the worker's last result comes before its exit
        proc.join()

    th = threading.Thread(target=pool_thread, daemon=True)
    th.start()
    t0 = time.monotonic()
    assert _backend([proc]).stop_workers([fut], 30.0) == []
    took = time.monotonic() - t0
    assert 1.9 < took < 20, took
    assert Path(marker + ".checkpoint").exists()
    th.join(10)
    assert proc.exitcode is not None  # it exited by itself: not killed


def test_an_idle_pool_process_neither_breaks_the_pool_nor_is_waited_for(tmp_path: Path) -> None:
    """Two workers, one run left in flight: the pool has started an idle replacement for the
    worker of the run that ended. A terminal's Ctrl-C and the driver's forwarded stop reach it
    as well; before, it died of them (SIGUSR1's and SIGINT's default actions) and the pool,
    broken, failed the run in flight and SIGTERMed its worker mid-checkpoint."""
    be = LocalBackend(2)
    try:
        first = be._pool.submit(_quick).result(timeout=60)
        marker = str(tmp_path / "run")
        run = be._pool.submit(_stoppable, marker, 0.5)
        _until(lambda: Path(marker + ".started").exists(), 60, "run started")
        pid = int(Path(marker + ".started").read_text())
        _until(lambda: _handles(pid, STOP_SIGNAL), 10, "run handles the stop")

        def idle() -> list[int]:
            return [p.pid for p in list(be._pool._processes.values())
                    if p.pid not in (pid, first) and not _exited(p)]  # fmt: skip

        _until(idle, 60, "idle replacement")
        end = time.monotonic() + 15  # past its start-up: waiting for work, Ctrl-C ignored
        while not all(_ignores(i, signal.SIGINT) for i in idle()) and time.monotonic() < end:
            time.sleep(0.02)
        for other in idle():
            os.kill(other, signal.SIGINT)  # a terminal's Ctrl-C reaches every process
        t0 = time.monotonic()
        assert be.stop_workers([run], 30.0) == []
        assert time.monotonic() - t0 < 20
        assert isinstance(run.exception(timeout=10), KeyboardInterrupt)  # not BrokenProcessPool
        assert Path(marker + ".checkpoint").exists()
        assert idle(), "the idle process was ended by a stop meant for runs"
    finally:  # a failed test leaves no run behind, nor a close that waits for one
        started = Path(str(tmp_path / "run") + ".started")
        if started.exists() and _handles(int(started.read_text()), STOP_SIGNAL):
            os.kill(int(started.read_text()), signal.SIGKILL)
        be.close(cancel=True)
