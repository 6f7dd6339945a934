"""What every ``sorl`` command's parsing shares: one-line usage errors, ``--video`` and
``--clip``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import NoReturn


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
