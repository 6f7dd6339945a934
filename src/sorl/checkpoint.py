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


#: Where classes pickled by earlier sorl versions live now: (old module, old name) -> new module.
_MOVED = {
    **{("sorl.config", c): f"sorl.algorithms.{m}"
       for c, m in (("DDPGConfig", "ddpg"), ("TD3Config", "td3"), ("SACConfig", "sac"))},
}  # fmt: skip
#: Old module prefixes -> new (sorl.agents held the base algorithms before 2026-12-24).
_RENAMED = (("sorl.agents.", "sorl.algorithms."),)


class _Unpickler(pickle.Unpickler):
    """Reads checkpoints of earlier versions: classes that moved are looked up where they
    are now (tests/test_checkpoint_migration.py)."""

    def find_class(self, module: str, name: str) -> Any:
        module = _MOVED.get((module, name), module)
        for old, new in _RENAMED:
            if module.startswith(old):
                module = new + module[len(old):]
        return super().find_class(module, name)


def restore_tree(saved: Any, like: Any, fix: str) -> Any:
    """A checkpoint's pytree ``saved`` in ``like``'s structure, as device arrays; a
    :class:`CheckpointError` ending in ``fix`` when its leaves' count or shapes differ."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    leaves, treedef = jax.tree.leaves(saved), jax.tree.structure(like)
    if len(leaves) != treedef.num_leaves or any(
            np.shape(x) != np.shape(y) for x, y in zip(leaves, jax.tree.leaves(like), strict=True)):
        raise CheckpointError(fix)
    return jax.tree.unflatten(treedef, [jnp.asarray(x) for x in leaves])


def load(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "latest.pkl"
    try:
        with path.open("rb") as f:
            payload = _Unpickler(f).load()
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
