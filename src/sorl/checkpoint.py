"""Atomic files: a reader never sees a half-written checkpoint or log."""

from __future__ import annotations

import contextlib
import errno
import os
import pickle
import tempfile
from pathlib import Path
from typing import Any

from sorl.errors import CheckpointError

FORMAT = 1


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file, fsync and rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            raise CheckpointError(
                f"disk full writing {path}; free space, then resume (the previous file is intact)"
            ) from None
        raise CheckpointError(f"cannot write {path}: {e.strerror}; check the directory") from None


def save(path: str | Path, payload: dict[str, Any]) -> None:
    """Pickle ``payload`` (config, agent and trainer state) to ``path`` atomically."""
    write_bytes_atomic(
        path, pickle.dumps({"format": FORMAT, **payload}, protocol=pickle.HIGHEST_PROTOCOL)
    )


def load(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "latest.pkl"
    try:
        with path.open("rb") as f:
            payload = pickle.load(f)
    except FileNotFoundError:
        raise CheckpointError(
            f"no checkpoint at {path}; pass a run directory or a .pkl file"
        ) from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as e:
        raise CheckpointError(
            f"checkpoint {path} is unreadable ({e}); use an earlier one"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a sorl checkpoint (format {FORMAT})")
    return payload
