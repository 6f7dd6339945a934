"""``sorl reproduce --commit``: commit each run's small result files (logs, summary, traces; not
checkpoints or TensorBoard events) to the git repository that holds the results directory as
the run ends, and the report at the end, so that a grid that runs for days keeps what it
finished."""

from __future__ import annotations

import subprocess
from pathlib import Path

from sorl.experiments.run.manifest import MANIFEST, ResultsError


def git_toplevel(path: Path) -> Path:
    """The work tree that holds ``path`` (which need not exist yet), or a :class:`ResultsError`."""
    where = path.resolve()
    while not where.is_dir():
        where = where.parent
    try:
        out = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=where,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as e:
        raise ResultsError(f"--commit needs git ({e}); install git or drop --commit") from None
    if out.returncode != 0:
        raise ResultsError(f"--commit: {path} is not inside a git work tree; choose --results "
                           "inside the repository (e.g. docs/results/NAME) or drop --commit")
    return Path(out.stdout.strip())


def result_paths(results: Path, run_dir: Path | None = None) -> list[Path]:
    """The files of ``results`` to keep in git: the manifest, the report and its figures, and
    each run's (or only ``run_dir``'s) result files
    (:func:`sorl.experiments.run.worker.result_files`)."""
    from sorl.experiments.run.worker import result_files

    paths = [p for p in (results / MANIFEST, results / "report.md") if p.exists()]
    if run_dir is None:
        paths += sorted((results / "figures").glob("*.png"))
        dirs = sorted((results / "runs").glob("*"))
    else:
        dirs = [run_dir]
    for d in dirs:
        paths += [d / f for f in result_files(d)]
    return paths


def commit_paths(paths: list[Path], message: str,
                 removed: list[Path] | None = None) -> str | None:
    """Commit exactly ``paths`` (forced past .gitignore; other staged changes are left alone),
    and the deletion of ``removed`` (files deleted from the work tree; those git never tracked
    are skipped). Returns None on success or when nothing changed, else git's one-line
    complaint."""
    removed = removed or []
    if not paths and not removed:
        return None
    top = git_toplevel((paths or removed)[0].parent)

    def relative(ps: list[Path]) -> list[str]:
        # resolve the parent: a removed file no longer resolves itself
        return [str((p.parent.resolve() / p.name).relative_to(top.resolve())) for p in ps]

    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", *args], cwd=top, capture_output=True, text=True,
                              timeout=60)

    rel = relative(paths)
    try:
        gone = git("ls-files", "--", *relative(removed)).stdout.splitlines() if removed else []
        if gone:
            rm = git("rm", "-q", "--cached", "--ignore-unmatch", "--", *gone)
            if rm.returncode != 0:
                return (rm.stderr.strip().splitlines() or ["git rm failed"])[-1]
        rel += gone
        if not rel:
            return None
        add = git("add", "-f", "--", *rel[: len(rel) - len(gone)]) if paths else None
        if add is not None and add.returncode != 0:
            return (add.stderr.strip().splitlines() or ["git add failed"])[-1]
        if git("diff", "--cached", "--quiet", "--", *rel).returncode == 0:
            return None  # already committed as they are
        c = git("commit", "-q", "--only", "-m", message, "--", *rel)
    except (OSError, subprocess.SubprocessError) as e:
        return str(e)
    if c.returncode != 0:
        return (c.stderr.strip().splitlines() or ["git commit failed"])[-1]
    return None
