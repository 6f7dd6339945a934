"""The grid loop (``sorl reproduce``): one run per worker process (or Ray task), skip finished
runs, resume interrupted ones, retry a crashed run once, and show one progress view for the
whole grid.

A run is complete when its ``summary.json`` exists. Runs are content-addressed
(:func:`sorl.experiments.grid.run_id`), so grids that share a run train it once. The results
directory and its manifest: :mod:`sorl.experiments.manifest`; where runs execute:
:mod:`sorl.experiments.backends`; the view: :mod:`sorl.experiments.progress`.

With ``commit=True`` (``sorl reproduce --commit``) each run's result files are committed as the
run ends (:mod:`sorl.experiments.commits`).

With ``stop_at`` (``--time-budget``/``--until``) a run starts only when its pessimistic predicted
duration fits (:mod:`sorl.experiments.budget`), and runs in flight stop at an episode end before
it with a checkpoint (state ``stopped``, resumable, not committed as complete). With ``carry``
as well (``--commit-checkpoints``) that checkpoint is committed, as are those of the runs in
flight when the grid is interrupted (Ctrl-C, SIGTERM), and a fresh clone resumes from it
(:mod:`sorl.experiments.carry`).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import shlex
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sorl import interrupt
from sorl.checkpoint import write_bytes_atomic
from sorl.experiments import budget as bud
from sorl.experiments import carry as carries
from sorl.experiments.backends import Backend, LocalBackend, RayBackend, needs_torcs
from sorl.experiments.commits import commit_paths, git_toplevel, result_paths
from sorl.experiments.cores import cpu_slots
from sorl.experiments.facts import git_commit, machine
from sorl.experiments.grid import Grid, RunSpec
from sorl.experiments.manifest import (
    MANIFEST,
    ResultsError,
    prepare_results,
    read_manifest,
    run_variants,
    write_manifest,
)
from sorl.experiments.progress import ProgressView, lines

#: Attempts per run and invocation: the first, and one retry.
ATTEMPTS = 2


# -- the grid loop ---------------------------------------------------------------------------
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
    #: The run's names in the manifest, ``grid:variant`` (a shared run has several).
    names: tuple[str, ...] = ()
    #: Under Ray: the node of each attempt (``host``, ``node_id``), as the run reported it
    #: when it started.
    nodes: list[dict[str, str]] = field(default_factory=list)

    @property
    def who(self) -> str:
        """The run id with what it is: ``so-ddpg-...-s0-1194d430 (avoid:so-ddpg-a-...)``."""
        return f"{self.spec.run_id} ({', '.join(self.names)})" if self.names else self.spec.run_id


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
    #: Runs at a time (``--workers``, or the cores or the Ray cluster's CPUs it defaulted to).
    workers: int = 0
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


#: How long a stopped grid waits for each worker to checkpoint and exit before killing it.
STOP_WAIT_S = 180.0


def run_grids(
    grids: list[Grid],
    results: Path,
    preset: str,
    *,
    workers: int | None,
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
    carry: bool = False,
) -> GridResult:
    """Run every run of ``grids`` into ``results`` (see the module docstring).

    ``reuse``: other results directories whose complete runs with the same run id (the same
    configuration, see :func:`sorl.experiments.grid.run_id`) are copied instead of trained.
    ``pin``: give each local worker its own cores (see :func:`cpu_slots`).
    ``stop_at``: the Unix time the budget ends (0: none); ``startup_s``, ``slack_s`` and
    ``fallback_rate`` are the prediction's constants (:mod:`sorl.experiments.budget`);
    ``rates_from``: results directories whose complete runs also inform the prediction.
    ``carry`` (with ``commit``): commit the checkpoints of the runs stopped at ``stop_at`` or
    in flight when the grid is interrupted, and start a run when some of its training fits.
    ``workers`` None: this machine's cores, or the Ray cluster's CPUs.
    """
    check_code(grids)
    carry = carry and commit  # a carry is a commit
    manifest = prepare_results(results, grids, preset)
    for d in reuse:
        if read_manifest(d) is None:
            raise ResultsError(f"--reuse {d}: not a results directory (no {MANIFEST}); check "
                               "the path")
    if commit:
        git_toplevel(results)  # fail before anything runs
    # a fresh clone: runs stopped by an earlier piece resume from their carried checkpoints
    restored = {r.run_id for r in unique_runs(grids)
                if carries.restore(results / "runs" / r.run_id)}
    backend: Backend
    if ray_address:
        torcs = any(needs_torcs(r.config) for r in unique_runs(grids))
        ray_backend = RayBackend(ray_address, workers, torcs=torcs)
        backend, workers = ray_backend, ray_backend.workers
    else:
        workers = workers or os.cpu_count() or 1
        backend = LocalBackend(workers)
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
    tracks = {g.name: g.generalise for g in grids}
    names = run_variants(manifest)
    states = [RunState(r, results / "runs" / r.run_id, budgets[r.run_id],
                       names=tuple(names.get(r.run_id, ())))
              for r in unique_runs(grids)]
    out = GridResult(workers=workers)
    for s in states:
        if not (s.dir / "summary.json").exists() and _copy_from(reuse, s):
            out.reused.append(s.spec.run_id)
        if (s.dir / "summary.json").exists():
            s.state = "skipped"
            out.skipped += 1
    t0 = time.perf_counter()
    view = ProgressView(states, progress)
    rates = bud.measure(results, fallback_rate, rates_from)

    def predicted(s: RunState) -> float:
        # a run resumes from its checkpoint; without one (a new machine) it starts again
        resumes = (s.dir / "checkpoints" / "latest.pkl").exists()
        done = lines(s.dir / "episodes.jsonl") if resumes else 0
        return bud.predict_s(s.spec.config, done, rates, startup_s)

    def margin(s: RunState) -> float:
        return bud.stop_margin_s(s.spec.config, rates, slack_s)

    def take() -> RunState | None:
        """The next queued run whose prediction fits in the budget (with carried checkpoints:
        whose first :data:`bud.CARRY_MIN_S` of training fit); the ones before it that do not fit
        never will (time only runs out, and predictions only grow) and are dropped."""
        while queue:
            s = queue.pop(0)
            need = predicted(s)
            if carry:  # it goes on in the next piece: some training must fit
                need = min(need, startup_s + bud.CARRY_MIN_S)
            need, left = need + margin(s), stop_at - time.time()
            if need <= left:
                return s
            s.state = "unstarted"
            out.not_started.append(s.spec.run_id)
            view.log(f"not started {s.who}: needs up to {bud.clock(need)}, "
                     f"{bud.clock(left)} left")
        return None

    if stop_at:
        view.log(f"time budget: until {time.strftime('%H:%M:%S', time.localtime(stop_at))} "
                 f"({bud.clock(stop_at - time.time())} left); predicting with "
                 f"{rates.describe()}")

    def keep(s: RunState, how: str = "", carried: list[Path] | None = None) -> None:
        """Commit ``s``'s results; a complete run takes its carry out of the tree, one stopped
        at the budget commits the ``carried`` checkpoint files."""
        complete = carried is None and (s.dir / "summary.json").exists()
        removed = carries.drop(s.dir) if complete else []
        if not commit:
            return
        write_manifest(results, manifest)
        err = commit_paths([*result_paths(results, s.dir), *(carried or [])],
                           f"results: {results.name} run {s.spec.run_id} ({how or s.state})",
                           removed=removed)
        if err:  # the files are on disk; only the commit is missing
            view.log(f"[yellow]not committed[/] {s.who}: {err}")

    running: dict[Any, RunState] = {}
    by_id = {s.spec.run_id: s for s in states}

    def absorb(msgs: list[dict[str, Any]]) -> None:
        """The runs' reports (Ray): where an attempt runs; a remote run's changed files, the
        logs before the checkpoints (so that the logs never hold fewer episodes)."""
        for m in msgs:
            s = by_id.get(str(m.get("run")))
            if s is None or m.get("attempt") != s.attempts:  # an earlier attempt's
                continue
            if m["kind"] == "start":
                s.nodes.append({"host": str(m["node"]), "node_id": str(m["node_id"])})
                view.log(f"{s.who} attempt {s.attempts} runs on {m['node']} (node "
                         f"{str(m['node_id'])[:8]})"
                         + ("" if m.get("shared") else " (no results dir there: its files "
                            "are sent here)"))
            elif m["kind"] == "files":
                order = sorted(m["files"], key=lambda f: (f.startswith("checkpoints/"),
                                                          f.endswith("/latest.pkl")))
                for rel in order:  # latest.pkl, which a resume reads, last
                    write_bytes_atomic(s.dir / rel, m["files"][rel])

    queue = [s for s in states if s.state == "pending"]
    token = manifest["token"] if ray_address else None
    slots = cpu_slots(workers) if (pin and not ray_address) else [None] * workers
    free = list(range(workers))
    slot_of: dict[Any, int] = {}
    for s in states:
        if s.spec.run_id in out.reused:
            view.log(f"reused {s.who}")
            keep(s, "reused")
        elif s.state == "skipped" and carries.carried(s.dir):
            keep(s, "complete; its carried checkpoint removed")  # its end's commit failed
        elif s.spec.run_id in restored:
            view.log(f"restored {s.who}: resumes from its carried checkpoint "
                     f"({lines(s.dir / 'episodes.jsonl')} episodes)")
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
                task = {"run_dir": str(s.dir), "config": config, "attempt": s.attempts,
                        "results": str(results), "token": token, "cpus": slots[slot],
                        "workers": workers, "matmul_flops": rate,
                        "generalise": list(tracks.get(s.spec.grid, ()))}
                h = backend.submit(task)
                running[h], slot_of[h] = s, slot
                view.log(f"start {s.who}" + (f" (attempt {s.attempts})"
                                                       if s.attempts > 1 else ""))
            interrupt.check()
            finished = backend.wait(list(running), timeout=1.0)
            absorb(backend.messages())  # a run's last reports arrive before its result
            for h in finished:
                s = running.pop(h)
                free.append(slot_of.pop(h))
                free.sort()
                try:
                    res = backend.result(h)
                except Exception as e:
                    s.errors.append(_error_line(e))
                    if s.attempts < ATTEMPTS:
                        view.log(f"[yellow]crashed[/] {s.who}: {s.errors[-1]}; retrying")
                        s.state = "pending"
                        queue.insert(0, s)
                    else:
                        s.state = "failed"
                        out.failed.append(s.spec.run_id)
                        _write_status(s)
                        view.log(f"[red]failed[/] {s.who}: {s.errors[-1]}")
                        keep(s)
                    continue
                for rel, data in (res.get("files") or {}).items():
                    write_bytes_atomic(s.dir / rel, data)
                if res["summary"].get("stop_reason") == "deadline":
                    # not complete (no summary.json), so not committed as such: resumable
                    s.state = "stopped"
                    out.stopped.append(s.spec.run_id)
                    _write_status(s)
                    n = res["summary"]["episodes"]
                    files = carries.carry(s.dir) if carry else []
                    where = ("committed (resumable on a fresh clone)" if files
                             else "kept (resumable)")
                    view.log(f"[yellow]stopped[/] {s.who} at the time budget after {n} "
                             f"episodes, checkpoint {where}")
                    if files:
                        keep(s, f"stopped at episode {n}, checkpoint carried", carried=files)
                    elif carry:
                        view.log(f"[yellow]not carried[/] {s.who}: no checkpoint in {s.dir} "
                                 "(trained on another node)")
                    continue
                s.state = "done"
                out.done += 1
                _write_status(s)
                sm = res["summary"]
                view.log(f"done  {s.who}: {sm['episodes']} episodes, "
                         f"{sm['stop_reason']}, {sm['wall_s']:.0f} s")
                keep(s)
                rates = bud.measure(results, fallback_rate, rates_from)
            view.update()
    except KeyboardInterrupt:
        # A terminal's Ctrl-C reaches the workers too; a SIGTERM (kill, a scheduler) or a kill
        # -INT reached only this process: pass it on. Each worker saves its checkpoint; no
        # stop is reported while one still trains.
        out.interrupted = True
        if running:
            view.log(f"stopping: waiting for {len(running)} run(s) in flight to checkpoint")
        for what in backend.stop_workers(list(running), STOP_WAIT_S):
            view.log(f"[red]killed[/] {what}: it did not stop within {STOP_WAIT_S:.0f} s "
                     "of the stop (its run resumes from its last periodic checkpoint)")
        try:
            absorb(backend.messages())  # a remote run's checkpoint of the stop
        except Exception as e:  # a cluster that went away with the stop: nothing more comes
            view.log(f"[yellow]no last reports[/] from the cluster: {_error_line(e)}")
        raise
    finally:
        backend.close(cancel=out.interrupted)  # the workers have saved their checkpoints
        if out.interrupted and carry:
            # a session's end (SIGTERM) or Ctrl-C: the runs in flight go on in the next piece
            for s in running.values():
                files = carries.carry(s.dir)
                if files:
                    keep(s, f"interrupted at episode {lines(s.dir / 'episodes.jsonl')}, "
                         "checkpoint carried", carried=files)
        view.close()
        out.wall_s = time.perf_counter() - t0
        inv.update(wall_s=round(out.wall_s, 1), finished=not out.interrupted,
                   runs_done=out.done, runs_skipped=out.skipped, runs_failed=out.failed,
                   runs_reused=out.reused)
        if ray_address:
            inv["nodes"] = {s.spec.run_id: s.nodes for s in states if s.nodes}
        if stop_at:
            preds = [predicted(s) for s in states if s.state in ("stopped", "unstarted")]
            # the longest run, or the runs packed on the workers, whichever is longer
            out.left_s = max(max(preds), sum(preds) / workers) if preds else 0.0
            inv.update(runs_stopped=out.stopped, runs_not_started=out.not_started,
                       predicted_left_s=round(out.left_s))
        write_manifest(results, manifest)
    return out


def check_code(grids: list[Grid], have: str | None = None) -> None:
    """Refuse, before anything is written, a grid whose ``code`` pin is not the sorl that runs
    (``have``: its commit, :func:`git_commit` by default), with the commands that fetch it."""
    for g in grids:
        if not g.code:
            continue
        have = git_commit() if have is None else have
        if have.startswith(g.code) and not have.endswith("-dirty"):
            continue
        tree = f"../sorl-{g.code[:12]}"
        raise ResultsError(
            f"grid {g.name} trains on sorl {g.code[:12]} (its `code`), this sorl is "
            f"{have[:12] + ('-dirty' if have.endswith('-dirty') else '')}: run it from that "
            f"commit, `git worktree add {tree} {g.code[:12]}` then `PYTHONPATH={tree}/src sorl "
            "reproduce ...` from this checkout")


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
    status: dict[str, Any] = {"run_id": s.spec.run_id, "variants": list(s.names),
                              "state": s.state, "attempts": s.attempts, "errors": s.errors}
    if s.state == "stopped":  # by the time budget, with its checkpoint: not a failure
        status["resumable"] = True
    if s.nodes:
        status["nodes"] = s.nodes
    write_bytes_atomic(s.dir / "status.json", (json.dumps(status, indent=2) + "\n").encode())


def command_line(argv: list[str]) -> str:
    """The invocation as a shell would show it."""
    return "sorl " + " ".join(shlex.quote(a) for a in argv)

