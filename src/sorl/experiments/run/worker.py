"""What one worker process does for one run: build the env and agent through the API, train
(resuming from the run's checkpoint if it has one), and record the speed facts.

Kept free of heavy imports at module level: spawned workers (and Ray workers) import this
module to unpickle :func:`execute_run`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from sorl import interrupt
from sorl.checkpoint import write_bytes_atomic
from sorl.experiments.generalise import converged
from sorl.training.records import DEADLINE

#: The small files of a run that are its results: what travels back from a Ray node without the
#: shared results dir, what ``--reuse`` copies and ``--commit`` commits (with the traces).
#: Checkpoints (they hold the replay buffer) and TensorBoard events are not results.
RESULT_FILES = ("config.toml", "episodes.jsonl", "evals.jsonl", "speed.json", "status.json",
                "generalisation.json", "summary.json")


def result_files(run_dir: Path) -> list[str]:
    """The result files ``run_dir`` has, relative to it: :data:`RESULT_FILES`, then traces.
    ``summary.json`` (which marks a run complete) comes last of the files."""
    names = [f for f in RESULT_FILES if (run_dir / f).exists()]
    names += [f"traces/{p.name}" for p in sorted((run_dir / "traces").glob("*.npz"))]
    return names


def run_files(run_dir: Path) -> list[str]:
    """Every file a run needs to resume elsewhere: its checkpoints (``latest.pkl`` first),
    ``progress.csv`` and its :func:`result_files`. Read in this order, the logs hold at least
    the episodes of the checkpoint read before them."""
    ckpts = sorted((run_dir / "checkpoints").glob("*.pkl"), key=lambda p: p.name != "latest.pkl")
    names = [f"checkpoints/{p.name}" for p in ckpts]
    return names + [f for f in ("progress.csv",) if (run_dir / f).exists()] + result_files(run_dir)


#: How often a Ray node without the results dir sends a run's changed files to the driver.
SHIP_EVERY_S = 10.0

#: Set to 1 on a Ray node (in the environment of its ``ray start``) to train there in a
#: temporary directory and send the files to the driver even if it sees the results dir.
SHIP_ENV = "SORL_SHIP_RESULTS"


def execute_run(task: dict[str, Any]) -> dict[str, Any]:
    """Train the run described by ``task`` (``run_dir``, ``config``; optionally ``results`` and
    ``token`` to detect a shared results dir; from a Ray backend ``inbox``, ``code``, ``seed``)
    and return its summary.

    A run directory that already holds a run is resumed (exactly, from its latest checkpoint;
    from scratch if it was killed before the first one).
    """
    if task.get("sigterm"):
        # the driver forwards every stop (STOP_SIGNAL; Ray's cancel is a SIGINT); checkpoint,
        # then stop. A worker of a background job comes with SIGINT ignored: kill -INT too.
        interrupt.sigterm_as_interrupt(sigint_even_if_ignored=True, forwarded=True)
    if task.get("code"):
        from sorl.errors import SorlError
        from sorl.experiments.run.facts import code_hash

        if (have := code_hash()) != task["code"]:
            raise SorlError(f"this node runs sorl {have}, the driver sorl {task['code']} "
                            "(content hashes): install the driver's sorl here")
    # before JAX starts: XLA sizes its thread pool to the cores this process may use
    if task.get("claim_core"):
        from sorl.experiments.run.cores import claim_core

        claim_core()
    elif task.get("cpus") and hasattr(os, "sched_setaffinity"):
        from sorl.experiments.run.cores import pin_threads

        pin_threads(set(task["cpus"]))
    rd = Path(task["run_dir"])
    ship = False
    if task.get("token"):
        # On a Ray node that does not see the driver's results dir, train in a temporary dir
        # and send the files back as they change (the checkpoints too: a retry resumes).
        m = Path(task["results"]) / "manifest.json"
        ship = (os.environ.get(SHIP_ENV) == "1"
                or not (m.exists() and task["token"] in m.read_text()))
    inbox = task.get("inbox")
    if inbox is not None:
        import platform

        import ray

        _put(inbox, {"kind": "start", "run": rd.name, "attempt": task.get("attempt"),
                     "node": platform.node(), "node_id": ray.get_runtime_context().get_node_id(),
                     "pid": os.getpid(), "shared": not ship})
    work = Path(tempfile.mkdtemp(prefix="sorl-run-")) / rd.name if ship else rd
    shipper = None
    try:
        if ship and task.get("seed") is not None:
            import ray

            for rel, data in ray.get(task["seed"]).items():
                write_bytes_atomic(work / rel, data)
        if ship and inbox is not None:
            shipper = _Shipper(work, inbox, {"run": rd.name, "attempt": task.get("attempt")})
        summary = _train(work, task["config"], task)
        out: dict[str, Any] = {"summary": summary}
        if ship:
            out["files"] = {f: (work / f).read_bytes() for f in result_files(work)}
        return out
    finally:
        if shipper is not None:
            shipper.stop()  # the last checkpoint (a stopped run's) reaches the driver
        if ship:
            shutil.rmtree(work.parent, ignore_errors=True)


def _put(inbox: Any, msg: dict[str, Any]) -> None:
    """Send ``msg`` to the driver's inbox and wait until it is there: every report of a run
    reaches the driver before its result."""
    import ray

    ray.get(inbox.put.remote(msg))


class _Shipper:
    """Send a run's changed :func:`run_files` to the driver's inbox every
    :data:`SHIP_EVERY_S` seconds, and once more on :meth:`stop`."""

    def __init__(self, work: Path, inbox: Any, about: dict[str, Any]):
        import threading

        self.work, self.inbox, self.about = work, inbox, about
        self._sent: dict[str, tuple[int, int]] = {}
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, name="sorl-ship", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._done.wait(SHIP_EVERY_S):
            self.ship()

    def ship(self) -> None:
        with self._lock:
            files: dict[str, bytes] = {}
            for rel in run_files(self.work):
                try:
                    st = (self.work / rel).stat()
                    if self._sent.get(rel) == (st.st_mtime_ns, st.st_size):
                        continue
                    files[rel] = (self.work / rel).read_bytes()
                    self._sent[rel] = (st.st_mtime_ns, st.st_size)
                except FileNotFoundError:  # replaced between the listing and the read
                    continue
            if files:
                _put(self.inbox, {"kind": "files", **self.about, "files": files})

    def stop(self) -> None:
        self._done.set()
        self._thread.join()
        self.ship()


def _train(rd: Path, config: dict[str, Any], task: dict[str, Any]) -> dict[str, Any]:
    import dataclasses

    from sorl.api import agent_from_config, make_env, train
    from sorl.config import TrainConfig, from_dict, validate
    from sorl.experiments.run.speed import flops_per_update

    cfg = validate(dataclasses.replace(from_dict(TrainConfig, config), run_dir=str(rd)))
    resume = (rd / "config.toml").exists() or (rd / "checkpoints" / "latest.pkl").exists()
    env = make_env(cfg.env, **cfg.env_kwargs)
    try:
        agent = agent_from_config(cfg, env)
        summary = train(agent, env, run_dir=rd, resume=resume)
        try:
            flops = flops_per_update(agent)
        except Exception:  # a speed fact must never fail a finished run
            flops = float("nan")
    finally:
        env.close()
    rate = task.get("matmul_flops")
    # What the run's lower bound needs: its updates, their cost, the machine's rate, and the
    # share of the machine it had (1 / concurrent runs, when they filled the cores).
    speed = {"updates": summary["updates"], "wall_s": summary["wall_s"],
             "flops_per_update": flops if flops == flops else None,
             "matmul_flops": rate if rate is not None and rate == rate else None,
             "concurrent_runs": int(task.get("workers") or 1),
             "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
             else os.cpu_count(), "machine_cores": os.cpu_count()}
    (rd / "speed.json").write_text(json.dumps(speed) + "\n")
    if generalise_now(task, summary):
        # now, while the checkpoint is on this machine: it is not committed
        _generalise(rd, tuple(task["generalise"]))
    return summary


def generalise_now(task: dict[str, Any], summary: dict[str, Any]) -> bool:
    """Whether the run that just returned ``summary`` is evaluated on its grid's unseen tracks
    now: it converged and is complete. One stopped at a time budget (``stop_reason``
    ``deadline``) has no ``summary.json`` yet, even after a first pass: it is evaluated when it
    ends, in a later piece."""
    return (bool(task.get("generalise")) and summary.get("stop_reason") != DEADLINE
            and converged(summary))


def _generalise(rd: Path, tracks: tuple[str, ...]) -> None:
    """Evaluate a converged run on unseen tracks; a failure is logged, never fails the run
    (``python -m sorl.experiments.generalise RUN_DIR`` redoes it on this machine)."""
    import logging

    from sorl.experiments.generalise import evaluate_run

    try:
        evaluate_run(rd, tracks)
    except Exception as e:
        logging.getLogger("sorl").warning(
            "generalisation of %s failed (%s); redo it with python -m "
            "sorl.experiments.generalise %s on this machine", rd.name, e, rd)
