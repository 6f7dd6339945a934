"""Measure the margins of the learning tests: steps to the bar per (case, seed), under the
numerics of this process.

The learning tests (``tests/test_learning.py``) pass when enough seeds reach a deterministic
evaluation return of 800 within a budget. This script runs the same cases for more seeds and a
larger budget and records, for each run, the step of the first passing evaluation (or none), so
that the budgets in the tests can be set with a measured margin. Run it once per numerics, e.g.

    python benchmarks/learning_margins.py --out a.jsonl
    XLA_FLAGS=--xla_cpu_multi_thread_eigen=false taskset -c 0 \
        python benchmarks/learning_margins.py --out b.jsonl --numerics 1thread

Each finished run is appended to ``--out`` as one JSON line at once (a killed sweep keeps what
it measured, and ``--skip-done`` continues it). ``--summary`` prints the table of several files.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _measure(case: str, seed: int, budget_factor: float) -> dict:
    import gymnasium as gym

    import sorl
    from sorl.runlog import read_jsonl
    from tests.test_learning import BAR, CASES, STOP

    extra, budget = CASES[case].settings, CASES[case].budget
    steps = int(budget * budget_factor)
    env = gym.make("InvertedPendulum-v5")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        extra = dict(extra)
        algo = extra.pop("algo", case)
        agent = sorl.make_agent(algo, env, seed=seed, warmup_steps=1000, **STOP, **extra)
        summary = sorl.train(agent, env, steps=steps, run_dir=Path(d) / case, progress=False)
        evals = read_jsonl(Path(d) / case / "evals.jsonl")
    env.close()
    passed = [e for e in evals if e["eval_return"] >= BAR]
    return {
        "case": case,
        "seed": seed,
        "budget": budget,
        "steps_run": summary["steps"],
        "first_pass_step": passed[0]["step"] if passed else None,
        "best_eval": max(e["eval_return"] for e in evals) if evals else None,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def _summary(files: list[str]) -> None:
    rows: dict[tuple[str, str], list[dict]] = {}
    for f in files:
        for line in Path(f).read_text().splitlines():
            r = json.loads(line)
            rows.setdefault((r["case"], r["numerics"]), []).append(r)
    print(f"{'case':8} {'numerics':10} {'budget':>7}  steps to the bar per seed (- = not reached)")
    for (case, num), rs in sorted(rows.items()):
        rs.sort(key=lambda r: r["seed"])
        cells = [
            f"s{r['seed']}:{r['first_pass_step'] if r['first_pass_step'] is not None else '-'}"
            for r in rs
        ]
        print(f"{case:8} {num:10} {rs[0]['budget']:>7}  {' '.join(cells)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=None, help="cases of tests/test_learning.py")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--budget-factor", type=float, default=1.5,
                   help="run this many times the test's step budget")
    p.add_argument("--numerics", default="default", help="a label for this process's numerics")
    p.add_argument("--out", default="learning_margins.jsonl")
    p.add_argument("--skip-done", action="store_true", help="skip (case, seed) already in --out")
    p.add_argument("--summary", nargs="+", metavar="FILE", help="print the table of these files")
    a = p.parse_args()
    if a.summary:
        _summary(a.summary)
        return
    from tests.test_learning import CASES

    out = Path(a.out)
    done = set()
    if a.skip_done and out.exists():
        done = {(r["case"], r["seed"]) for r in map(json.loads, out.read_text().splitlines())}
    for case in a.cases or list(CASES):
        for seed in a.seeds:
            if (case, seed) in done:
                continue
            r = _measure(case, seed, a.budget_factor)
            r.update(numerics=a.numerics, xla_flags=os.environ.get("XLA_FLAGS", ""))
            with out.open("a") as f:
                f.write(json.dumps(r) + "\n")
            print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
