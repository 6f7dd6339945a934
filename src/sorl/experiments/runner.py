"""Run grids: one run per worker process (or Ray task), skip finished runs, resume interrupted
ones, retry a crashed run once, and show one progress view for the whole grid.

Results directory layout::

    RESULTS/manifest.json          grids, preset, hashes, the planned runs, every invocation
    RESULTS/runs/<run_id>/         a trainer run directory (+ speed.json, status.json)

A run is complete when its ``summary.json`` exists. Runs are content-addressed
(:func:`sorl.experiments.grid.run_id`), so grids that share a run train it once.

With ``commit=True`` (``sorl reproduce --commit``) each run's small result files (logs, summary,
traces; not checkpoints or TensorBoard events) are committed to the git repository that holds
the results directory as the run ends, so a grid that runs for days keeps what it finished.

With ``stop_at`` (``--time-budget``/``--until``) a run starts only when its pessimistic predicted
duration fits (:mod:`sorl.experiments.budget`), and runs in flight stop at an episode end before
it with a checkpoint (state ``stopped``, resumable, not committed as complete).
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime as dt
import json
import multiprocessing as mp
import os
import platform
import shlex
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sorl.checkpoint import write_bytes_atomic
from sorl.errors import SorlError
from sorl.experiments import budget as bud
from sorl.experiments.grid import Grid, RunSpec

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1
#: Attempts per run and invocation: the first, and one retry.
ATTEMPTS = 2


class ResultsError(SorlError):
    """The results directory belongs to another grid or preset, or is not a results dir."""


class RayError(SorlError):
    """Ray is missing or the cluster address does not answer."""


# -- manifest ----------------------------------------------------------------------------------
def read_manifest(results: Path) -> dict[str, Any] | None:
    p = results / MANIFEST
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        raise ResultsError(
            f"{p} is not valid JSON; restore it or choose another --results"
        ) from None


def write_manifest(results: Path, m: dict[str, Any]) -> None:
    write_bytes_atomic(results / MANIFEST, (json.dumps(m, indent=2) + "\n").encode())


def _grid_entry(g: Grid) -> dict[str, Any]:
    runs = g.runs()
    return {
        "title": g.title,
        "file": _rel(g.path),
        "file_sha256": g.file_sha256,
        "plan_hash": g.plan_hash(),
        "episodes": g.episodes,
        "max_episode_steps": g.max_steps(),
        "env": g.env,
        "variants": {
            v.name: {
                "algo": v.algo,
                "reward": v.reward,
                "label": v.label,
                "target": g.target_for(v),
                "runs": [r.run_id for r in runs if r.variant == v.name],
            }
            for v in g.variants
        },
        "claims": [
            {"id": c.id, "text": c.text, "kind": c.kind, "pairs": [list(p) for p in c.pairs],
             "variants": list(c.variants), "baseline": c.baseline,
             **({"alpha": c.alpha, "correction": c.correction} if c.kind == "survival" else {})}
            for c in g.claims
        ],
    }


def _rel(p: Path) -> str:
    """``p`` relative to the working directory when under it (portable in a report)."""
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def prepare_results(results: Path, grids: list[Grid], preset: str) -> dict[str, Any]:
    """Create or check ``results``'s manifest for these grids; refuses a foreign results dir.

    Raises :class:`ResultsError` (nothing written) when the directory holds another preset,
    another grid, another definition of the same grid, or is a non-empty non-results dir (one
    that holds only Markdown files, such as a protocol committed before the first run, is not).
    """
    m = read_manifest(results)
    if m is None:
        # Markdown files alone are a protocol written before the first run (PROTOCOL.md)
        if results.exists() and any(not (p.is_file() and p.suffix == ".md")
                                    for p in results.iterdir()):
            raise ResultsError(f"{results} is not empty and has no {MANIFEST}: not a sorl "
                               "results directory; choose a new or empty --results")
        m = {"version": MANIFEST_VERSION, "token": uuid.uuid4().hex, "preset": preset,
             "grids": {}, "invocations": []}
        for g in grids:
            m["grids"][g.name] = _grid_entry(g)
        return m
    if m.get("preset") != preset:
        raise ResultsError(f"{results} holds preset {m.get('preset')!r} results, not {preset!r}; "
                           "use that preset or another --results")
    for g in grids:
        old = m["grids"].get(g.name)
        if old is None:
            raise ResultsError(f"{results} holds grid(s) {', '.join(m['grids'])}, not "
                               f"{g.name}; use another --results")
        if old["plan_hash"] != g.plan_hash():
            raise ResultsError(f"{results} holds another definition of grid {g.name} (plan "
                               f"{old['plan_hash']}, file now gives {g.plan_hash()}); use "
                               "another --results")
    for g in grids:  # more seeds than before: add their runs
        new = _grid_entry(g)
        for vname, v in new["variants"].items():
            have = m["grids"][g.name]["variants"][vname]["runs"]
            have.extend(r for r in v["runs"] if r not in have)
    return m


# -- machine facts ---------------------------------------------------------------------------
def git_commit(cwd: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the source tree (with ``-dirty`` if it has changes)."""
    root = cwd or Path(__file__).resolve().parents[3]
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha or "unknown") + ("-dirty" if dirty.strip() else "")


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


# -- committing results as runs end --------------------------------------------------------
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
    (:func:`sorl.experiments.worker.result_files`)."""
    from sorl.experiments.worker import result_files

    paths = [p for p in (results / MANIFEST, results / "report.md") if p.exists()]
    if run_dir is None:
        paths += sorted((results / "figures").glob("*.png"))
        dirs = sorted((results / "runs").glob("*"))
    else:
        dirs = [run_dir]
    for d in dirs:
        paths += [d / f for f in result_files(d)]
    return paths


def commit_paths(paths: list[Path], message: str) -> str | None:
    """Commit exactly ``paths`` (forced past .gitignore; other staged changes are left alone).
    Returns None on success or when nothing changed, else git's one-line complaint."""
    if not paths:
        return None
    top = git_toplevel(paths[0].parent)
    rel = [str(p.resolve().relative_to(top.resolve())) for p in paths]

    def git(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", *args], cwd=top, capture_output=True, text=True,
                              timeout=60)

    try:
        add = git("add", "-f", "--", *rel)
        if add.returncode != 0:
            return (add.stderr.strip().splitlines() or ["git add failed"])[-1]
        if git("diff", "--cached", "--quiet", "--", *rel).returncode == 0:
            return None  # already committed as they are
        c = git("commit", "-q", "--only", "-m", message, "--", *rel)
    except (OSError, subprocess.SubprocessError) as e:
        return str(e)
    if c.returncode != 0:
        return (c.stderr.strip().splitlines() or ["git commit failed"])[-1]
    return None


# -- backends --------------------------------------------------------------------------------
class _Backend:
    """Where tasks run: ``submit`` returns a handle, ``wait`` returns the finished handles."""

    def submit(self, task: dict[str, Any]) -> Any:
        raise NotImplementedError

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        raise NotImplementedError

    def result(self, handle: Any) -> dict[str, Any]:
        raise NotImplementedError

    def close(self, cancel: bool = False) -> None:
        pass


class _Broken(Exception):
    """The process pool lost a worker: every task in flight failed with it."""


class LocalBackend(_Backend):
    """A spawn-context process pool; each worker process runs one run and exits (isolation:
    a run's JAX state or TORCS cannot leak into the next)."""

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = self._new()

    def _new(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                      max_tasks_per_child=1)

    def submit(self, task: dict[str, Any]) -> Any:
        from sorl.experiments.worker import execute_run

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
            raise _Broken(str(e) or "a worker process died") from None

    def close(self, cancel: bool = False) -> None:
        self._pool.shutdown(wait=True, cancel_futures=cancel)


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


class RayBackend(_Backend):
    """The same runs as Ray tasks (one CPU each) on an existing cluster, or a private local
    instance for ``local``. Workers must import sorl (same environment)."""

    def __init__(self, address: str, workers: int):
        try:
            import ray
        except ImportError:
            raise RayError("--ray needs Ray: pip install 'sorl[ray]' (ray[default])") from None
        self.ray = ray
        self._owned = False
        kw: dict[str, Any] = {"log_to_driver": False, "ignore_reinit_error": True,
                              "include_dashboard": False}
        try:
            if address == "local":
                ray.init(num_cpus=workers, _node_ip_address="127.0.0.1", **kw)
                self._owned = True
            else:
                if address != "auto":
                    _probe(address)
                ray.init(address=address, **kw)
        except RayError:
            raise
        except Exception as e:  # ConnectionError, RuntimeError from ray.init
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise RayError(f"--ray {address}: cannot connect ({msg})") from None
        from sorl.experiments.worker import execute_run

        # max_calls=1: a fresh worker process per run, as in the local pool.
        self._remote = ray.remote(num_cpus=1, max_retries=0, max_calls=1)(execute_run)

    def submit(self, task: dict[str, Any]) -> Any:
        return self._remote.remote(task)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        return list(done)

    def result(self, handle: Any) -> dict[str, Any]:
        return self.ray.get(handle)

    def close(self, cancel: bool = False) -> None:
        if self._owned:
            self.ray.shutdown()
        else:
            self.ray.shutdown()  # disconnects this driver; the cluster keeps running


# -- the grid loop ---------------------------------------------------------------------------
def _lines(p: Path) -> int:
    try:
        return p.read_bytes().count(b"\n")
    except OSError:
        return 0


def _error_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[-1] if text else ''}".strip()


@dataclass
class RunState:
    spec: RunSpec
    dir: Path
    budget: int
    attempts: int = 0
    errors: list[str] = field(default_factory=list)
    state: str = "pending"  # pending | running | done | failed | skipped | stopped | unstarted


@dataclass
class GridResult:
    """What an invocation did."""

    done: int = 0
    skipped: int = 0
    failed: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    interrupted: bool = False
    #: With a time budget: runs stopped with a checkpoint (resumable), runs not started, and
    #: the predicted wall time of the rest at ``workers`` runs at a time (pessimistic).
    stopped: list[str] = field(default_factory=list)
    not_started: list[str] = field(default_factory=list)
    left_s: float = 0.0

    @property
    def undone(self) -> bool:
        """The time budget left runs to do (exit status 3 of ``sorl reproduce``)."""
        return bool(self.stopped or self.not_started)


def unique_runs(grids: list[Grid]) -> list[RunSpec]:
    """The runs of ``grids``, each shared run once, interleaved by seed so that partial results
    cover every variant early."""
    seen: dict[str, RunSpec] = {}
    for g in grids:
        for r in g.runs():
            seen.setdefault(r.run_id, r)
    return sorted(seen.values(), key=lambda r: r.seed)


def run_grids(
    grids: list[Grid],
    results: Path,
    preset: str,
    *,
    workers: int,
    ray_address: str | None = None,
    command: str = "",
    progress: bool = True,
    rate_fn: Callable[[], float] | None = None,
    commit: bool = False,
    reuse: tuple[Path, ...] = (),
    pin: bool = True,
    stop_at: float = 0.0,
    startup_s: float = bud.STARTUP_S,
    slack_s: float = bud.STOP_SLACK_S,
    fallback_rate: float = bud.FALLBACK_STEPS_PER_S,
    rates_from: tuple[Path, ...] = (),
) -> GridResult:
    """Run every run of ``grids`` into ``results`` (see the module docstring).

    ``reuse``: other results directories whose complete runs with the same run id (the same
    configuration, see :func:`sorl.experiments.grid.run_id`) are copied instead of trained.
    ``pin``: give each local worker its own cores (see :func:`cpu_slots`).
    ``stop_at``: the Unix time the budget ends (0: none); ``startup_s``, ``slack_s`` and
    ``fallback_rate`` are the prediction's constants (:mod:`sorl.experiments.budget`);
    ``rates_from``: results directories whose complete runs also inform the prediction.
    """
    manifest = prepare_results(results, grids, preset)
    for d in reuse:
        if read_manifest(d) is None:
            raise ResultsError(f"--reuse {d}: not a results directory (no {MANIFEST}); check "
                               "the path")
    if commit:
        git_toplevel(results)  # fail before anything runs
    backend: _Backend = (RayBackend(ray_address, workers) if ray_address
                         else LocalBackend(workers))
    results.mkdir(parents=True, exist_ok=True)
    rate = float("nan")
    if rate_fn is not None:
        rate = rate_fn()  # before the workers start: the machine is otherwise idle
    inv = {
        "command": command,
        "started": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "commit": git_commit(),
        "machine": machine(),
        "workers": workers,
        "backend": f"ray:{ray_address}" if ray_address else "local",
        "matmul_flops": rate,
        "finished": False,
    }
    if stop_at:
        inv["stop_at"] = dt.datetime.fromtimestamp(stop_at, dt.UTC).isoformat(timespec="seconds")
    manifest["invocations"].append(inv)
    write_manifest(results, manifest)
    budgets = {r.run_id: int(r.config["episodes"]) for r in unique_runs(grids)}
    states = [RunState(r, results / "runs" / r.run_id, budgets[r.run_id])
              for r in unique_runs(grids)]
    out = GridResult()
    for s in states:
        if not (s.dir / "summary.json").exists() and _copy_from(reuse, s):
            out.reused.append(s.spec.run_id)
        if (s.dir / "summary.json").exists():
            s.state = "skipped"
            out.skipped += 1
    t0 = time.perf_counter()
    view = _View(states, progress)
    rates = bud.measure(results, fallback_rate, rates_from)

    def predicted(s: RunState) -> float:
        # a run resumes from its checkpoint; without one (a new machine) it starts again
        resumes = (s.dir / "checkpoints" / "latest.pkl").exists()
        done = _lines(s.dir / "episodes.jsonl") if resumes else 0
        return bud.predict_s(s.spec.config, done, rates, startup_s)

    def margin(s: RunState) -> float:
        return bud.stop_margin_s(s.spec.config, rates, slack_s)

    def take() -> RunState | None:
        """The next queued run whose prediction fits in the budget; the ones before it that do
        not fit never will (time only runs out, and predictions only grow) and are dropped."""
        while queue:
            s = queue.pop(0)
            need, left = predicted(s) + margin(s), stop_at - time.time()
            if need <= left:
                return s
            s.state = "unstarted"
            out.not_started.append(s.spec.run_id)
            view.log(f"not started {s.spec.run_id}: needs up to {bud.clock(need)}, "
                     f"{bud.clock(left)} left")
        return None

    if stop_at:
        view.log(f"time budget: until {time.strftime('%H:%M:%S', time.localtime(stop_at))} "
                 f"({bud.clock(stop_at - time.time())} left); predicting with "
                 f"{rates.describe()}")

    def keep(s: RunState, how: str = "") -> None:
        if not commit:
            return
        write_manifest(results, manifest)
        err = commit_paths(result_paths(results, s.dir),
                           f"results: {results.name} run {s.spec.run_id} ({how or s.state})")
        if err:  # the files are on disk; only the commit is missing
            view.log(f"[yellow]not committed[/] {s.spec.run_id}: {err}")

    running: dict[Any, RunState] = {}
    queue = [s for s in states if s.state == "pending"]
    token = manifest["token"] if ray_address else None
    slots = cpu_slots(workers) if (pin and not ray_address) else [None] * workers
    free = list(range(workers))
    slot_of: dict[Any, int] = {}
    for s in states:
        if s.spec.run_id in out.reused:
            view.log(f"reused {s.spec.run_id}")
            keep(s, "reused")
    try:
        while queue or running:
            while queue and len(running) < workers:
                if stop_at:
                    got = take()
                    if got is None:
                        break
                    s = got
                else:
                    s = queue.pop(0)
                s.attempts += 1
                s.state = "running"
                s.dir.mkdir(parents=True, exist_ok=True)
                slot = free.pop(0)
                config = s.spec.config
                if stop_at:  # stop_at_unix is bookkeeping: the run id does not change
                    config = {**config, "stop_at_unix": stop_at - margin(s)}
                task = {"run_dir": str(s.dir), "config": config,
                        "results": str(results), "token": token, "cpus": slots[slot],
                        "workers": workers, "matmul_flops": rate}
                h = backend.submit(task)
                running[h], slot_of[h] = s, slot
                view.log(f"start {s.spec.run_id}" + (f" (attempt {s.attempts})"
                                                       if s.attempts > 1 else ""))
            for h in backend.wait(list(running), timeout=1.0):
                s = running.pop(h)
                free.append(slot_of.pop(h))
                free.sort()
                try:
                    res = backend.result(h)
                except Exception as e:
                    s.errors.append(_error_line(e))
                    if s.attempts < ATTEMPTS:
                        view.log(f"[yellow]crashed[/] {s.spec.run_id}: {s.errors[-1]}; retrying")
                        s.state = "pending"
                        queue.insert(0, s)
                    else:
                        s.state = "failed"
                        out.failed.append(s.spec.run_id)
                        _write_status(s)
                        view.log(f"[red]failed[/] {s.spec.run_id}: {s.errors[-1]}")
                        keep(s)
                    continue
                for rel, data in (res.get("files") or {}).items():
                    write_bytes_atomic(s.dir / rel, data)
                if res["summary"].get("stop_reason") == "deadline":
                    # not complete (no summary.json), so not committed as such: resumable
                    s.state = "stopped"
                    out.stopped.append(s.spec.run_id)
                    _write_status(s)
                    view.log(f"[yellow]stopped[/] {s.spec.run_id} at the time budget after "
                             f"{res['summary']['episodes']} episodes, checkpoint kept "
                             "(resumable)")
                    continue
                s.state = "done"
                out.done += 1
                _write_status(s)
                sm = res["summary"]
                view.log(f"done  {s.spec.run_id}: {sm['episodes']} episodes, "
                         f"{sm['stop_reason']}, {sm['wall_s']:.0f} s")
                keep(s)
                rates = bud.measure(results, fallback_rate, rates_from)
            view.update()
    except KeyboardInterrupt:
        # The workers got the same SIGINT: each saves its checkpoint; wait for them.
        out.interrupted = True
        raise
    finally:
        backend.close(cancel=out.interrupted)
        view.close()
        out.wall_s = time.perf_counter() - t0
        inv.update(wall_s=round(out.wall_s, 1), finished=not out.interrupted,
                   runs_done=out.done, runs_skipped=out.skipped, runs_failed=out.failed,
                   runs_reused=out.reused)
        if stop_at:
            preds = [predicted(s) for s in states if s.state in ("stopped", "unstarted")]
            # the longest run, or the runs packed on the workers, whichever is longer
            out.left_s = max(max(preds), sum(preds) / workers) if preds else 0.0
            inv.update(runs_stopped=out.stopped, runs_not_started=out.not_started,
                       predicted_left_s=round(out.left_s))
        write_manifest(results, manifest)
    return out


def cpu_slots(workers: int) -> list[list[int] | None]:
    """The cores of each of ``workers`` local worker slots: this process's cores split evenly
    (worker i gets every workers-th core from i), so that runs do not contend for cores — XLA
    sizes its thread pool to the cores it may use. No pinning (None) when there are more workers
    than cores, or for a single worker."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if workers < 2 or workers > len(cores):
        return [None] * workers
    return [cores[i::workers] for i in range(workers)]


def _copy_from(reuse: tuple[Path, ...], s: RunState) -> bool:
    """Copy a complete run with ``s``'s id from a ``reuse`` directory (its result files and
    traces, not checkpoints); True if one was found."""
    from sorl.experiments.worker import result_files

    for d in reuse:
        src = d / "runs" / s.spec.run_id
        if not (src / "summary.json").exists():
            continue
        # summary.json last: it marks the run complete, so an interrupted copy is not one
        names = [f for f in result_files(src) if f != "summary.json"] + ["summary.json"]
        for f in names:
            write_bytes_atomic(s.dir / f, (src / f).read_bytes())
        return True
    return False


def _write_status(s: RunState) -> None:
    status: dict[str, Any] = {"run_id": s.spec.run_id, "state": s.state,
                              "attempts": s.attempts, "errors": s.errors}
    if s.state == "stopped":  # by the time budget, with its checkpoint: not a failure
        status["resumable"] = True
    write_bytes_atomic(s.dir / "status.json", (json.dumps(status, indent=2) + "\n").encode())


class _View:
    """One rich progress view for the grid: runs done/total, episodes across runs, ETA."""

    def __init__(self, states: list[RunState], enabled: bool):
        self.states = states
        self._p = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._p = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"), console=Console(stderr=True),
        )
        self._p.start()
        runs, eps, total = self._counts()
        self._runs = self._p.add_task("runs", total=len(states), completed=runs, info="")
        self._eps = self._p.add_task("episodes", total=total, completed=eps, info="")

    def _counts(self) -> tuple[int, int, int]:
        runs = eps = total = 0
        for s in self.states:
            n = _lines(s.dir / "episodes.jsonl")
            eps += n
            if s.state in ("done", "skipped", "failed", "stopped", "unstarted"):
                runs += 1
                total += n  # a finished run's unused budget is not coming
            else:
                total += max(n, s.budget)
        return runs, eps, total

    def update(self) -> None:
        if self._p is None:
            return
        runs, eps, total = self._counts()
        failed = sum(s.state == "failed" for s in self.states)
        running = sum(s.state == "running" for s in self.states)
        self._p.update(self._runs, completed=runs,
                       info=f"{running} running" + (f", {failed} failed" if failed else ""))
        self._p.update(self._eps, completed=eps, total=total, info="")

    def log(self, msg: str) -> None:
        if self._p is not None:
            self._p.console.print(f"[dim]{time.strftime('%H:%M:%S')}[/] {msg}")
        else:  # no live view (not a terminal, or --no-progress): plain lines
            import re

            plain = re.sub(r"\[/?[a-z ]*\]", "", msg)
            print(f"{time.strftime('%H:%M:%S')} {plain}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._p is not None:
            self.update()
            self._p.stop()
            self._p = None


def command_line(argv: list[str]) -> str:
    """The invocation as a shell would show it."""
    return "sorl " + " ".join(shlex.quote(a) for a in argv)

