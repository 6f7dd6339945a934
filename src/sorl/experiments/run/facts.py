"""Provenance facts recorded in a results manifest and its report: the source tree's git commit
and the machine (cores, CPU model, Python, host)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any


def git_commit(cwd: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the source tree (with ``-dirty`` if it has changes)."""
    root = cwd or Path(__file__).resolve().parents[4]
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha or "unknown") + ("-dirty" if dirty.strip() else "")


def commits_of(path: Path) -> list[tuple[str, str, str]]:
    """(short sha, date, subject) of every commit that changed ``path``, oldest first; empty
    outside a git checkout."""
    p = Path(path).resolve()
    try:
        out = subprocess.run(["git", "log", "--reverse", "--format=%h%x09%as%x09%s", "--", p.name],
                             cwd=p.parent, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [tuple(line.split("\t", 2)) for line in out.splitlines() if line.count("\t") == 2]  # type: ignore[misc]


def machine() -> dict[str, Any]:
    """Cores and CPU model of this machine."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count() or 1, "cpu": model, "python": platform.python_version(),
            "host": platform.node()}


def code_hash() -> str:
    """A content hash of the imported sorl package's Python sources (12 hex digits): the same
    on two machines exactly when they run the same sorl, whether or not either is a git
    checkout (a Ray node may have it from a wheel)."""
    import hashlib

    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:12]
