"""The grid loop (``sorl reproduce``): one run per worker process (or Ray task), skip finished
runs, resume interrupted ones, retry a crashed run once, and show one progress view for the
whole grid.

A run is complete when its ``summary.json`` exists. Runs are content-addressed
(:func:`sorl.experiments.plan.grid.run_id`), so grids that share a run train it once. The results
directory and its manifest: :mod:`sorl.experiments.run.manifest`; where runs execute:
:mod:`sorl.experiments.run.backends`; the view: :mod:`sorl.experiments.run.progress`.

With ``commit=True`` (``sorl reproduce --commit``) each run's result files are committed as the
run ends (:mod:`sorl.experiments.run.commits`).

With a time budget (``--time-budget``/``--until``) a run starts only when its pessimistic
predicted duration fits (:mod:`sorl.experiments.run.budget`), and runs in flight stop at an
episode end before it with a checkpoint (state ``stopped``, resumable, not committed as
complete). With ``carry`` as well (``--commit-checkpoints``) that checkpoint is committed, as
are those of the runs in flight when the grid is interrupted (Ctrl-C, SIGTERM), and a fresh
clone resumes from it (:mod:`sorl.experiments.run.carry`).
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
from sorl.experiments.plan.grid import Grid, RunSpec
from sorl.experiments.run import budget as bud
from sorl.experiments.run import carry as carries
from sorl.experiments.run.backends import Backend, LocalBackend, RayBackend, needs_torcs
from sorl.experiments.run.commits import commit_paths, git_toplevel, result_paths
from sorl.experiments.run.cores import cpu_slots
from sorl.experiments.run.facts import git_commit, machine
from sorl.experiments.run.manifest import (
    MANIFEST,
    ResultsError,
    close_unended,
    prepare_results,
    read_manifest,
    run_variants,
    write_manifest,
)
from sorl.experiments.run.progress import ProgressView, lines
from sorl.training.records import DEADLINE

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
    carry: bool = False,
    reuse: tuple[Path, ...] = (),
    pin: bool = True,
    budget: bud.TimeBudget | None = None,
) -> GridResult:
    """Run every run of ``grids`` into ``results`` (see the module docstring).

    ``workers`` None: this machine's cores, or the Ray cluster's CPUs. ``rate_fn``: the
    machine's speed (matmul FLOP/s), measured before the workers start. ``reuse``: other results
    directories whose complete runs with the same run id (the same configuration, see
    :func:`sorl.experiments.plan.grid.run_id`) are copied instead of trained. ``pin``: give each
    local worker its own cores (see :func:`cpu_slots`). ``budget``: when the piece ends (none by
    default) and how runs are predicted (:class:`~sorl.experiments.run.budget.TimeBudget`).
    ``carry`` (with ``commit``): commit the checkpoints of the runs stopped at the budget's end
    or in flight when the grid is interrupted, and start a run when some of its training fits.
    """
    budget = budget or bud.TimeBudget()
    check_code(grids)
    manifest = prepare_results(results, grids, preset)
    for d in reuse:
        if read_manifest(d) is None:
            raise ResultsError(f"--reuse {d}: not a results directory (no {MANIFEST}); check "
                               "the path")
    if commit:
        git_toplevel(results)  # fail before anything runs
    runs = unique_runs(grids)
    # a fresh clone: runs stopped by an earlier piece resume from their carried checkpoints
    restored = {r.run_id for r in runs if carries.restore(results / "runs" / r.run_id)}
    backend: Backend
    if ray_address:
        ray_backend = RayBackend(ray_address, workers,
                                 torcs=any(needs_torcs(r.config) for r in runs))
        backend, workers = ray_backend, ray_backend.workers
    else:
        workers = workers or os.cpu_count() or 1
        backend = LocalBackend(workers)
    results.mkdir(parents=True, exist_ok=True)
    # before the workers start: the machine is otherwise idle
    rate = rate_fn() if rate_fn is not None else float("nan")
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
    if budget.stop_at:
        inv["stop_at"] = dt.datetime.fromtimestamp(budget.stop_at, dt.UTC).isoformat(
            timespec="seconds")
    close_unended(manifest)
    manifest["invocations"].append(inv)
    write_manifest(results, manifest)
    loop = _GridLoop(grids, runs, results, manifest, inv, backend, workers, rate,
                     progress=progress, commit=commit, carry=carry and commit, reuse=reuse,
                     pin=pin and not ray_address, budget=budget, ray=bool(ray_address))
    return loop.run(restored)


class _GridLoop:
    """One invocation's grid loop: the runs' states, the queue, the runs in flight and where
    each runs, and what is reported and committed as each ends."""

    def __init__(self, grids: list[Grid], runs: list[RunSpec], results: Path,
                 manifest: dict[str, Any], inv: dict[str, Any], backend: Backend, workers: int,
                 rate: float, *, progress: bool, commit: bool, carry: bool,
                 reuse: tuple[Path, ...], pin: bool, budget: bud.TimeBudget, ray: bool) -> None:
        self.results, self.manifest, self.inv = results, manifest, inv
        self.backend, self.workers, self.rate = backend, workers, rate
        self.commit, self.carry, self.budget, self.ray = commit, carry, budget, ray
        self.tracks = {g.name: g.generalise for g in grids}
        names = run_variants(manifest)
        self.states = [RunState(r, results / "runs" / r.run_id, int(r.config["episodes"]),
                                names=tuple(names.get(r.run_id, ())))
                       for r in runs]
        self.by_id = {s.spec.run_id: s for s in self.states}
        self.out = GridResult(workers=workers)
        for s in self.states:
            if not (s.dir / "summary.json").exists() and _copy_from(reuse, s):
                self.out.reused.append(s.spec.run_id)
            if (s.dir / "summary.json").exists():
                s.state = "skipped"
                self.out.skipped += 1
        self.t0 = time.perf_counter()
        self.view = ProgressView(self.states, progress)
        self.rates = self._measure()
        self.queue = [s for s in self.states if s.state == "pending"]
        self.token = manifest["token"] if ray else None
        self.slots = cpu_slots(workers) if pin else [None] * workers
        self.free = list(range(workers))
        self.running: dict[Any, RunState] = {}
        self.slot_of: dict[Any, int] = {}

    # -- predictions -------------------------------------------------------------------------
    def _measure(self) -> bud.Rates:
        return bud.measure(self.results, self.budget.fallback_rate, self.budget.rates_from)

    def predicted(self, s: RunState) -> float:
        # a run resumes from its checkpoint; without one (a new machine) it starts again
        resumes = (s.dir / "checkpoints" / "latest.pkl").exists()
        done = lines(s.dir / "episodes.jsonl") if resumes else 0
        return bud.predict_s(s.spec.config, done, self.rates, self.budget.startup_s)

    def margin(self, s: RunState) -> float:
        return bud.stop_margin_s(s.spec.config, self.rates, self.budget.slack_s)

    def take(self) -> RunState | None:
        """The next queued run (with a budget: whose prediction fits in it; with carried
        checkpoints: whose first :data:`bud.CARRY_MIN_S` of training fit); the ones before it
        that do not fit never will (time only runs out, and predictions only grow) and are
        dropped."""
        stop_at = self.budget.stop_at
        while self.queue:
            s = self.queue.pop(0)
            if not stop_at:
                return s
            need = self.predicted(s)
            if self.carry:  # it goes on in the next piece: some training must fit
                need = min(need, self.budget.startup_s + bud.CARRY_MIN_S)
            need, left = need + self.margin(s), stop_at - time.time()
            if need <= left:
                return s
            s.state = "unstarted"
            self.out.not_started.append(s.spec.run_id)
            self.view.log(f"not started {s.who}: needs up to {bud.clock(need)}, "
                          f"{bud.clock(left)} left")
        return None

    # -- what is kept ------------------------------------------------------------------------
    def keep(self, s: RunState, how: str = "", carried: list[Path] | None = None) -> None:
        """Commit ``s``'s results; a complete run takes its carry out of the tree, one stopped
        at the budget commits the ``carried`` checkpoint files."""
        complete = carried is None and (s.dir / "summary.json").exists()
        removed = carries.drop(s.dir) if complete else []
        if not self.commit:
            return
        write_manifest(self.results, self.manifest)
        err = commit_paths([*result_paths(self.results, s.dir), *(carried or [])],
                           f"results: {self.results.name} run {s.spec.run_id} "
                           f"({how or s.state})", removed=removed)
        if err:  # the files are on disk; only the commit is missing
            self.view.log(f"[yellow]not committed[/] {s.who}: {err}")

    def absorb(self, msgs: list[dict[str, Any]]) -> None:
        """The runs' reports (Ray): where an attempt runs; a remote run's changed files, the
        logs before the checkpoints (so that the logs never hold fewer episodes)."""
        for m in msgs:
            s = self.by_id.get(str(m.get("run")))
            if s is None or m.get("attempt") != s.attempts:  # an earlier attempt's
                continue
            if m["kind"] == "start":
                s.nodes.append({"host": str(m["node"]), "node_id": str(m["node_id"])})
                self.view.log(f"{s.who} attempt {s.attempts} runs on {m['node']} (node "
                              f"{str(m['node_id'])[:8]})"
                              + ("" if m.get("shared") else " (no results dir there: its "
                                 "files are sent here)"))
            elif m["kind"] == "files":
                order = sorted(m["files"], key=lambda f: (f.startswith("checkpoints/"),
                                                          f.endswith("/latest.pkl")))
                for rel in order:  # latest.pkl, which a resume reads, last
                    write_bytes_atomic(s.dir / rel, m["files"][rel])

    # -- the loop ----------------------------------------------------------------------------
    def run(self, restored: set[str]) -> GridResult:
        self._announce(restored)
        try:
            while self.queue or self.running:
                while self.queue and len(self.running) < self.workers:
                    s = self.take()
                    if s is None:
                        break
                    self._start(s)
                interrupt.check()
                finished = self.backend.wait(list(self.running), timeout=1.0)
                self.absorb(self.backend.messages())  # a run's last reports come before its end
                for h in finished:
                    self._ended(h)
                self.view.update()
        except KeyboardInterrupt:
            self.out.interrupted = True
            self._stop_workers()
            raise
        finally:
            self._close()
        return self.out

    def _announce(self, restored: set[str]) -> None:
        if self.budget.stop_at:
            left = self.budget.stop_at - time.time()
            self.view.log(f"time budget: until "
                          f"{time.strftime('%H:%M:%S', time.localtime(self.budget.stop_at))} "
                          f"({bud.clock(left)} left); predicting with {self.rates.describe()}")
        for s in self.states:
            if s.spec.run_id in self.out.reused:
                self.view.log(f"reused {s.who}")
                self.keep(s, "reused")
            elif s.state == "skipped" and carries.carried(s.dir):
                self.keep(s, "complete; its carried checkpoint removed")  # its end's commit failed
            elif s.spec.run_id in restored:
                self.view.log(f"restored {s.who}: resumes from its carried checkpoint "
                              f"({lines(s.dir / 'episodes.jsonl')} episodes)")

    def _start(self, s: RunState) -> None:
        s.attempts += 1
        s.state = "running"
        s.dir.mkdir(parents=True, exist_ok=True)
        slot = self.free.pop(0)
        config = s.spec.config
        if self.budget.stop_at:  # stop_at_unix is bookkeeping: the run id does not change
            config = {**config, "stop_at_unix": self.budget.stop_at - self.margin(s)}
        task = {"run_dir": str(s.dir), "config": config, "attempt": s.attempts,
                "results": str(self.results), "token": self.token, "cpus": self.slots[slot],
                "workers": self.workers, "matmul_flops": self.rate,
                "generalise": list(self.tracks.get(s.spec.grid, ()))}
        h = self.backend.submit(task)
        self.running[h], self.slot_of[h] = s, slot
        self.view.log(f"start {s.who}" + (f" (attempt {s.attempts})" if s.attempts > 1 else ""))

    def _ended(self, h: Any) -> None:
        """A run's worker returned (or raised): done, stopped at the budget, retried or
        failed."""
        s = self.running.pop(h)
        self.free.append(self.slot_of.pop(h))
        self.free.sort()
        try:
            res = self.backend.result(h)
        except Exception as e:
            self._crashed(s, e)
            return
        for rel, data in (res.get("files") or {}).items():
            write_bytes_atomic(s.dir / rel, data)
        if res["summary"].get("stop_reason") == DEADLINE:
            self._stopped(s, res["summary"]["episodes"])
            return
        s.state = "done"
        self.out.done += 1
        _write_status(s)
        sm = res["summary"]
        self.view.log(f"done  {s.who}: {sm['episodes']} episodes, "
                      f"{sm['stop_reason']}, {sm['wall_s']:.0f} s")
        self.keep(s)
        self.rates = self._measure()

    def _crashed(self, s: RunState, e: Exception) -> None:
        s.errors.append(_error_line(e))
        if s.attempts < ATTEMPTS:
            self.view.log(f"[yellow]crashed[/] {s.who}: {s.errors[-1]}; retrying")
            s.state = "pending"
            self.queue.insert(0, s)
            return
        s.state = "failed"
        self.out.failed.append(s.spec.run_id)
        _write_status(s)
        self.view.log(f"[red]failed[/] {s.who}: {s.errors[-1]}")
        self.keep(s)

    def _stopped(self, s: RunState, episodes: int) -> None:
        """Stopped at the time budget: not complete (no summary.json), so not committed as
        such; resumable, and with ``carry`` its checkpoint is committed."""
        s.state = "stopped"
        self.out.stopped.append(s.spec.run_id)
        _write_status(s)
        files = carries.carry(s.dir) if self.carry else []
        where = "committed (resumable on a fresh clone)" if files else "kept (resumable)"
        self.view.log(f"[yellow]stopped[/] {s.who} at the time budget after {episodes} "
                      f"episodes, checkpoint {where}")
        if files:
            self.keep(s, f"stopped at episode {episodes}, checkpoint carried", carried=files)
        elif self.carry:
            self.view.log(f"[yellow]not carried[/] {s.who}: no checkpoint in {s.dir} "
                          "(trained on another node)")

    def _stop_workers(self) -> None:
        """A terminal's Ctrl-C reaches the workers too; a SIGTERM (kill, a scheduler) or a kill
        -INT reached only this process: pass it on. Each worker saves its checkpoint; no stop
        is reported while one still trains."""
        if self.running:
            self.view.log(f"stopping: waiting for {len(self.running)} run(s) in flight to "
                          "checkpoint")
        for what in self.backend.stop_workers(list(self.running), STOP_WAIT_S):
            self.view.log(f"[red]killed[/] {what}: it did not stop within {STOP_WAIT_S:.0f} s "
                          "of the stop (its run resumes from its last periodic checkpoint)")
        try:
            self.absorb(self.backend.messages())  # a remote run's checkpoint of the stop
        except Exception as e:  # a cluster that went away with the stop: nothing more comes
            self.view.log(f"[yellow]no last reports[/] from the cluster: {_error_line(e)}")

    def _close(self) -> None:
        """The one way out: the backend closed, carried checkpoints of an interrupted piece
        committed, the invocation's record written."""
        out, inv = self.out, self.inv
        self.backend.close(cancel=out.interrupted)  # the workers have saved their checkpoints
        if out.interrupted and self.carry:
            # a session's end (SIGTERM) or Ctrl-C: the runs in flight go on in the next piece
            for s in self.running.values():
                files = carries.carry(s.dir)
                if files:
                    self.keep(s, f"interrupted at episode {lines(s.dir / 'episodes.jsonl')}, "
                              "checkpoint carried", carried=files)
        self.view.close()
        out.wall_s = time.perf_counter() - self.t0
        inv.update(wall_s=round(out.wall_s, 1), finished=not out.interrupted,
                   runs_done=out.done, runs_skipped=out.skipped, runs_failed=out.failed,
                   runs_reused=out.reused)
        if self.ray:
            inv["nodes"] = {s.spec.run_id: s.nodes for s in self.states if s.nodes}
        if self.budget.stop_at:
            preds = [self.predicted(s) for s in self.states
                     if s.state in ("stopped", "unstarted")]
            # the longest run, or the runs packed on the workers, whichever is longer
            out.left_s = max(max(preds), sum(preds) / self.workers) if preds else 0.0
            inv.update(runs_stopped=out.stopped, runs_not_started=out.not_started,
                       predicted_left_s=round(out.left_s))
        write_manifest(self.results, self.manifest)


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
    from sorl.experiments.run.worker import result_files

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

