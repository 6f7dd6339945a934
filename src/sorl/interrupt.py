"""SIGTERM stops a run as Ctrl-C does: schedulers, ``kill`` and ``timeout`` send SIGTERM, and a
run that took it for a hard kill would lose the work since its last periodic checkpoint.

Either signal that lands inside an :func:`atomic` block is raised when the block ends: a training
step's compiled call consumes (donates) the agent's state, and a stop between that call and the
assignment of its result would leave an agent whose arrays are deleted, and no checkpoint."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

#: Exit status of a command stopped by SIGTERM (128 + 15), as the shell reports one killed by it.
EXIT_TERMINATED = 128 + signal.SIGTERM

_terminated = False
_depth = 0  # atomic blocks open
_pending = False  # a stop came inside one
_stopping = False  # a stop has been raised or is pending: a forwarded one is then a duplicate
_undelivered = False  # a stop has come since this run began: check() raises it (again)

#: The signal a driver (``sorl reproduce``) sends its workers to stop them: a worker that is
#: already stopping (its own Ctrl-C from the terminal) ignores it, where a second SIGINT or
#: SIGTERM would cut its checkpoint short.
STOP_SIGNAL = signal.SIGUSR1


def terminated() -> bool:
    """Whether this process has received SIGTERM since :func:`sigterm_as_interrupt`."""
    return _terminated


def how() -> str:
    """How the stop came, for the one line a command prints on the way out."""
    return "terminated (SIGTERM)" if _terminated else "interrupted"


def exit_status() -> int:
    """The exit status of a command stopped by SIGTERM (143) or by Ctrl-C (130)."""
    return EXIT_TERMINATED if _terminated else 128 + signal.SIGINT


def check() -> None:
    """Raise KeyboardInterrupt if a stop has come (SIGTERM, Ctrl-C or a driver's forwarded
    stop, once handlers are installed). Loops call it at their safe points: the handler's own
    exception is lost when the signal lands in a finaliser or a garbage-collector callback (JAX
    has one), which report and swallow it (seen: a grid worker stopped during pretraining
    trained its run on to the end)."""
    if _terminated or _undelivered:
        raise KeyboardInterrupt


def begin() -> None:
    """A run's start: a Ctrl-C or forwarded stop that came before it was handled by what ran
    before (an earlier run in this process), so :func:`check` forgets it."""
    global _undelivered
    _undelivered = False


@contextlib.contextmanager
def atomic() -> Iterator[None]:
    """A block that a stop (Ctrl-C, SIGTERM) must not split: one that comes inside it raises
    KeyboardInterrupt as the block ends. Only where :func:`sigterm_as_interrupt` installed the
    handlers; elsewhere signals act as they would."""
    global _depth, _pending
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        due = _depth == 0 and _pending
        if _depth == 0:
            _pending = False  # also when the block ended by an exception of its own
    if due:
        raise KeyboardInterrupt


def _stop() -> None:
    global _pending, _stopping, _undelivered
    _stopping = _undelivered = True
    if _depth and not _pending:
        _pending = True
        return
    # at once, out of a blocking wait too (a sleep, a socket); and a second stop inside a block
    # that does not end (a hung call) is not deferred
    raise KeyboardInterrupt


def _raise(signum: int, frame: FrameType | None) -> None:
    global _terminated
    _terminated = True
    # a second SIGTERM kills at once, as users expect of a stop that hangs; every write is
    # atomic, so the last complete checkpoint survives that
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _stop()


def _interrupt(signum: int, frame: FrameType | None) -> None:
    _stop()


def _forwarded(signum: int, frame: FrameType | None) -> None:
    if not _stopping:
        _stop()


def sigterm_as_interrupt(*, sigint_even_if_ignored: bool = False,
                         forwarded: bool = False) -> None:  # fmt: skip
    """Raise KeyboardInterrupt on the first SIGTERM, in this process's main thread (a no-op in
    other threads, and where SIGTERM is ignored on purpose); Ctrl-C's own handler, where it is
    Python's default, is replaced by one that waits for the end of an :func:`atomic` block.

    ``sigint_even_if_ignored``: also where SIGINT came in ignored, as a shell starts a
    background job (``cmd &``): ``kill -INT`` then stops this process too (a terminal's Ctrl-C
    reaches only the foreground job). ``forwarded`` (a grid's worker): :data:`STOP_SIGNAL`
    stops it as well, and a SIGINT or STOP_SIGNAL while it is stopping already is ignored."""
    global _terminated, _pending, _stopping, _undelivered
    if threading.current_thread() is not threading.main_thread():
        return
    current = signal.getsignal(signal.SIGINT)
    if current is signal.default_int_handler or (
        sigint_even_if_ignored and current is signal.SIG_IGN
    ):
        # a worker gets a terminal's Ctrl-C and its driver's forwarded stop, in either order:
        # whichever comes second must not cut the checkpoint short
        signal.signal(signal.SIGINT, _forwarded if forwarded else _interrupt)
    if forwarded:
        signal.signal(STOP_SIGNAL, _forwarded)
    _stopping = _undelivered = False
    if signal.getsignal(signal.SIGTERM) is signal.SIG_IGN:
        return
    _terminated = _pending = False
    signal.signal(signal.SIGTERM, _raise)
