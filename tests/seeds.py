"""Run one learning case for several seeds at once, in child processes, and decide k of n.

A learning test claims "ALGO learns InvertedPendulum", not "seed 0 follows this path on this
CPU": on another machine (other kernels, other rounding) one seed can take another path. So a
case passes when at least ``k`` of ``n`` seeds reach the bar within the budget. The seeds run
concurrently (one process each) and the decision is taken as soon as it is certain: the
remaining runs are stopped once ``k`` have passed, or once too many have failed for ``k`` to be
reachable.

``python -m tests.seeds CASE SEED BUDGET RUN_DIR`` is the child: one run with early stop at the
first passing evaluation.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class SeedResult:
    seed: int
    passed: bool
    first_pass_step: int | None
    best: float | None
    steps: int
    stopped: bool = False  # ended by the decision, not by the run itself


def _read(run_dir: Path, bar: float) -> tuple[int | None, float | None]:
    f = run_dir / "evals.jsonl"
    if not f.exists():
        return None, None
    evals = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
    ok = [e for e in evals if e["eval_return"] >= bar and e["eval_survived"] >= 1.0]
    best = max((e["eval_return"] for e in evals), default=None)
    return (ok[0]["step"] if ok else None), best


def _steps(run_dir: Path) -> int:
    f = run_dir / "summary.json"
    return int(json.loads(f.read_text())["steps"]) if f.exists() else -1


def _child_env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # n processes on a few cores: one XLA thread each, or they fight over the cores. For DDPG and
    # SAC this gives the same trajectories as the default numerics (measured); TD3's budget was
    # measured under both (tests/test_learning.py). A caller's own XLA_FLAGS are kept.
    env.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    return env


def run_seeds(
    case: str, seeds: list[int], k: int, budget: int, root: Path, bar: float, timeout_s: float
) -> tuple[bool, list[SeedResult]]:
    """Train ``case`` for every seed at once; True when at least ``k`` reach ``bar``."""
    procs: dict[int, subprocess.Popen[bytes]] = {}
    logs = {}
    for s in seeds:
        rd = root / f"{case}-s{s}"
        logs[s] = (root / f"{case}-s{s}.log").open("wb")
        procs[s] = subprocess.Popen(
            [sys.executable, "-m", "tests.seeds", case, str(s), str(budget), str(rd)],
            cwd=ROOT, stdout=logs[s], stderr=subprocess.STDOUT,
            env=_child_env(),
        )
    results: dict[int, SeedResult] = {}
    t0 = time.monotonic()
    try:
        while len(results) < len(seeds):
            for s, p in procs.items():
                if s in results or p.poll() is None:
                    continue
                rd = root / f"{case}-s{s}"
                if p.returncode != 0:
                    tail = (root / f"{case}-s{s}.log").read_text()[-2000:]
                    raise RuntimeError(f"{case} seed {s} exited {p.returncode}:\n{tail}")
                step, best = _read(rd, bar)
                results[s] = SeedResult(s, step is not None, step, best, _steps(rd))
            passed = sum(r.passed for r in results.values())
            failed = sum(not r.passed for r in results.values())
            if passed >= k or len(seeds) - failed < k:
                break
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"{case}: no decision after {timeout_s:.0f} s")
            time.sleep(0.5)
    finally:
        for s, p in procs.items():
            if p.poll() is None:
                p.kill()
                p.wait()
                rd = root / f"{case}-s{s}"
                step, best = _read(rd, bar)
                results.setdefault(s, SeedResult(s, False, step, best, -1, stopped=True))
            logs[s].close()
    ordered = [results[s] for s in seeds]
    return sum(r.passed for r in ordered) >= k, ordered


@dataclass
class FullResult:
    """A run trained to its whole budget: its training failures and its first passing
    evaluation (of the agent as it acts: gated for an SO agent)."""

    case: str
    seed: int
    failures: int
    steps: int
    first_pass_step: int | None

    @property
    def per_100k(self) -> float:
        return self.failures / max(self.steps, 1) * 1e5


def _read_full(case: str, seed: int, run_dir: Path, bar: float) -> FullResult:
    def rows(name: str) -> list[dict]:
        f = run_dir / name
        return [json.loads(x) for x in f.read_text().splitlines() if x.strip()]

    passed = [e["step"] for e in rows("evals.jsonl")
              if e.get("eval_return_gated", e["eval_return"]) >= bar
              and e.get("eval_survived_gated", e["eval_survived"]) >= 1.0]  # fmt: skip
    failures = sum(bool(e["terminated"]) for e in rows("episodes.jsonl"))
    return FullResult(case, seed, failures, _steps(run_dir), passed[0] if passed else None)


def run_full(cases: list[str], seeds: list[int], budget: int, root: Path, bar: float,
             timeout_s: float) -> dict[tuple[str, int], FullResult]:  # fmt: skip
    """Train every case for every seed at once, each to its whole ``budget`` (no early stop:
    training failures are compared over the same steps)."""
    procs = {}
    for case in cases:
        for s in seeds:
            rd = root / f"{case}-s{s}"
            log = (root / f"{case}-s{s}.log").open("wb")
            procs[case, s] = (subprocess.Popen(
                [sys.executable, "-m", "tests.seeds", case, str(s), str(budget), str(rd), "full"],
                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=_child_env()), log)
    try:
        for (case, s), (p, log) in procs.items():
            p.wait(timeout=timeout_s)
            log.close()
            if p.returncode != 0:
                tail = (root / f"{case}-s{s}.log").read_text()[-2000:]
                raise RuntimeError(f"{case} seed {s} exited {p.returncode}:\n{tail}")
    finally:
        for p, log in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
            log.close()
    return {k: _read_full(*k, root / f"{k[0]}-s{k[1]}", bar) for k in procs}


def _child(case: str, seed: int, budget: int, run_dir: str, full: bool = False) -> None:
    import gymnasium as gym

    import sorl
    from tests.test_learning import CASES, SAFETY_CASES, STOP

    extra = dict((CASES | SAFETY_CASES)[case].settings)
    algo = extra.pop("algo", case)
    stop = dict(STOP)
    if full:
        for k in ("stop_return", "stop_after_evals"):
            stop.pop(k)
    sv = extra.get("survival", {})
    if sv.get("pretrain_steps"):  # the run writes its own pretraining dataset
        extra["survival"] = {**sv, "pretrain": f"{run_dir}-pretrain"}
    env = gym.make("InvertedPendulum-v5")
    agent = sorl.make_agent(algo, env, seed=seed, warmup_steps=1000, **stop, **extra)
    sorl.train(agent, env, steps=budget, run_dir=run_dir, progress=False)


if __name__ == "__main__":
    _child(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4],
           full=sys.argv[5:] == ["full"])
