"""What every ``sorl`` command shares: one-line usage errors, ``--video`` and ``--clip``, and
the recorder behind ``--video``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    from sorl.video import EpisodeRecorder


class Parser(argparse.ArgumentParser):
    """argparse whose bad input is one line, ``PROG: error: MESSAGE (see PROG --help)``, and
    exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def fail(prog: str, e: Exception) -> int:
    """Print ``e`` as ``PROG: error: ...``; exit status 2."""
    print(f"{prog}: error: {e}", file=sys.stderr)
    return 2


def video_path(text: str) -> Path:
    """``--video FILE``: an .mp4 or .gif path whose folder can be written."""
    from sorl.video import check_video_path

    try:
        return check_video_path(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def clip(text: str) -> tuple[float, float]:
    """``--clip FROM:TO``: a stretch of track in metres."""
    a, sep, b = text.partition(":")
    try:
        lo, hi = float(a), float(b)
    except ValueError:
        lo = hi = math.nan
    if not sep or not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise argparse.ArgumentTypeError(f"expected FROM:TO metres with 0 <= FROM < TO "
                                         f"(e.g. 930:1030), not {text!r}")  # fmt: skip
    return lo, hi


class Recording:
    """``--video``'s recorder for one command (``recorder``: None without ``--video``), with one
    way out: leaving the ``with`` normally finishes its files (``videos``: path, frames, fps,
    AVOID frames of each), leaving it by an error or a stop deletes them half-written."""

    def __init__(self) -> None:
        self.recorder: EpisodeRecorder | None = None
        self.videos: list[dict[str, Any]] = []

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if self.recorder is None:
            return
        if exc_type is None:
            self.videos = self.recorder.close()
        else:
            self.recorder.abort()
