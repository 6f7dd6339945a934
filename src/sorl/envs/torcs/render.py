"""``sorl torcs drive --render DIR``: screenshots of a real TORCS window under Xvfb."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["drive_rendered"]


def drive_rendered(track: Any, policy: Any, args: argparse.Namespace) -> int:
    """Not available yet: TORCS starts a race with a window only through its menus."""
    print(
        "sorl torcs: error: --render is not available: torcs-bin -r runs results-only races "
        "without a window, and a windowed race needs TORCS's menus (use --plot PNG for a map "
        "of the driven line)",
        file=sys.stderr,
    )
    return 1
