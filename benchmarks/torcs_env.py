"""Benchmark the real-TORCS env: steps/s (one instance, and two in a vector env) with the fixed
proportional controller, and the cost of a reset: the fork server's next race against a TORCS
relaunch (``reset_fork_over_relaunch``).

    .venv/bin/python benchmarks/torcs_env.py [--steps N] [--resets N] [--out PATH]

``--baseline-src DIR`` instead compares this checkout's env with another sorl's (DIR: its
``src``, e.g. of ``git worktree add ../sorl-base COMMIT``): one env's steps/s, each measured in
a fresh process, the two alternating for ``--rounds`` rounds; prints this / baseline (the
median round's ratio), e.g. to show that ``render_mode=None`` costs what the env cost before.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from sorl.envs.torcs.controllers import pcontroller
from sorl.envs.torcs.env import TorcsLaneKeepingEnv


def single(steps: int) -> dict[str, float]:
    """Steps/s of one env driven by the pcontroller (episodes relaunch as they end)."""
    env = TorcsLaneKeepingEnv(max_episode_steps=3000)
    try:
        obs, _ = env.reset()
        done_steps, resets, t_reset = 0, 0, 0.0
        t0 = time.perf_counter()
        while done_steps < steps:
            obs, _, term, trunc, _ = env.step(pcontroller(obs))
            done_steps += 1
            if term or trunc:
                t1 = time.perf_counter()
                obs, _ = env.reset()
                t_reset += time.perf_counter() - t1
                resets += 1
        wall = time.perf_counter() - t0
    finally:
        env.close()
    return {
        "steps": done_steps,
        "wall_s": wall,
        "steps_per_s": done_steps / (wall - t_reset),
        "steps_per_s_incl_resets": done_steps / wall,
        "episodes_reset": resets,
    }


def vector(steps: int, n: int = 2, mode: str = "async") -> dict[str, float]:
    """Total env steps/s of ``n`` envs in a vector env (``make_vec`` ``mode``)."""
    from sorl.envs.torcs.vector import make_vec

    venv = make_vec(n, mode=mode, max_episode_steps=3000)
    try:
        obs, _ = venv.reset(seed=0)
        t0 = time.perf_counter()
        k = 0
        while k * n < steps:
            obs, *_ = venv.step(np.stack([pcontroller(o) for o in obs]))
            k += 1
        wall = time.perf_counter() - t0
    finally:
        venv.close()
    return {"envs": n, "mode": mode, "steps": k * n, "wall_s": wall, "steps_per_s": k * n / wall}


def resets(count: int) -> tuple[dict[str, float], dict[str, float]]:
    """Wall time of ``reset()`` after a short episode, with the fork server (end the race,
    handshake, fork, first obs) and with a relaunch (kill, launch, handshake, first obs), the
    two alternating episode by episode; (fork, relaunch). The first reset of each env (its
    launch) is left out."""
    envs = {"fork": TorcsLaneKeepingEnv(), "relaunch": TorcsLaneKeepingEnv(fork_server=False)}
    ms: dict[str, list[float]] = {k: [] for k in envs}
    try:
        for i in range(count + 1):
            for k, env in envs.items():
                t0 = time.perf_counter()
                obs, _ = env.reset()
                if i:
                    ms[k].append((time.perf_counter() - t0) * 1000)
                for _ in range(10):
                    obs, *_ = env.step(pcontroller(obs))
    finally:
        for env in envs.values():
            env.close()
    def summary(v: list[float]) -> dict[str, float]:
        v = sorted(v)
        return {"count": count, "median_ms": statistics.median(v), "mean_ms": statistics.fmean(v),
                "p90_ms": v[int(0.9 * (len(v) - 1))], "max_ms": v[-1]}

    return summary(ms["fork"]), summary(ms["relaunch"])


def _single_in(src: str | None, steps: int) -> dict[str, float]:
    """:func:`single` in a fresh process importing sorl from ``src`` (None: this checkout's)."""
    import subprocess

    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (src, env.get("PYTHONPATH")) if p)
    out = subprocess.run([sys.executable, __file__, "--single-json", "--steps", str(steps)],
                         env=env, capture_output=True, text=True, check=True).stdout  # fmt: skip
    return json.loads(out.strip().splitlines()[-1])


def against_baseline(src: str, steps: int, rounds: int, out: Path) -> int:
    """This checkout's one-env steps/s over ``src``'s, alternating fresh processes."""
    base = str(Path(src).resolve())
    load0 = os.getloadavg()[0]
    rows = []
    for i in range(rounds):
        a, b = _single_in(None, steps), _single_in(base, steps)
        rows.append({"this": a, "baseline": b, "ratio": a["steps_per_s"] / b["steps_per_s"]})
        print(f"round {i + 1}: this {a['steps_per_s']:.0f} steps/s, baseline "
              f"{b['steps_per_s']:.0f} steps/s, ratio {rows[-1]['ratio']:.3f}")  # fmt: skip
    ratios = sorted(r["ratio"] for r in rows)
    med = statistics.median(ratios)
    print(f"this / baseline ({base}): {med:.3f} (median of {rounds} rounds; range "
          f"{ratios[0]:.3f}-{ratios[-1]:.3f}); load average {load0:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after")  # fmt: skip
    result = {"baseline_src": base, "steps": steps, "rounds": rows, "ratio_median": med,
              "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "loadavg_1min_before": load0,
                          "loadavg_1min_after": os.getloadavg()[0]}}  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written to {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=30000)
    ap.add_argument("--resets", type=int, default=40)
    ap.add_argument("--out", type=Path, default=None,
                    help="JSON (default benchmarks/out/torcs_env.json, or "
                         "torcs_env_vs_baseline.json with --baseline-src)")  # fmt: skip
    ap.add_argument("--baseline-src", metavar="DIR", default=None,
                    help="compare one env's steps/s with the sorl in DIR (its src/)")
    ap.add_argument("--rounds", type=int, default=3, help="with --baseline-src (default 3)")
    ap.add_argument("--single-json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.single_json:
        import sorl

        print(json.dumps({**single(args.steps), "sorl": str(Path(sorl.__file__).parent)}))
        return 0
    if args.baseline_src is not None:
        if not (Path(args.baseline_src) / "sorl" / "__init__.py").is_file():
            ap.error(f"--baseline-src {args.baseline_src}: no sorl package there (name its src/)")
        out = args.out or Path("benchmarks/out/torcs_env_vs_baseline.json")
        return against_baseline(args.baseline_src, args.steps, args.rounds, out)
    args.out = args.out or Path("benchmarks/out/torcs_env.json")
    load0 = os.getloadavg()[0]
    one, two, piped = single(args.steps), vector(args.steps), vector(args.steps, mode="pipelined")
    fork, relaunch = resets(args.resets)
    result = {
        "single": one,
        "vector2": two,
        "vector2_pipelined": piped,
        "reset": fork,
        "reset_relaunch": relaunch,
        "machine": {
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "loadavg_1min_before": load0,
            "loadavg_1min_after": os.getloadavg()[0],
        },
    }
    s, v, r = result["single"], result["vector2"], result["reset"]
    vp = result["vector2_pipelined"]
    print(f"one env:      {s['steps_per_s']:8.0f} steps/s "
          f"({s['steps_per_s_incl_resets']:.0f} incl. {s['episodes_reset']} resets)")
    print(f"two envs:     {v['steps_per_s']:8.0f} steps/s total (AsyncVectorEnv)")
    print(f"two envs:     {vp['steps_per_s']:8.0f} steps/s total (pipelined, one process)")
    rr = result["reset_relaunch"]
    result["reset_fork_over_relaunch"] = r["median_ms"] / rr["median_ms"]
    print(f"reset:        {r['median_ms']:8.1f} ms median, p90 {r['p90_ms']:.1f} ms, "
          f"max {r['max_ms']:.1f} ms (the fork server's next race)")
    print(f"relaunch:     {rr['median_ms']:8.1f} ms median, p90 {rr['p90_ms']:.1f} ms, "
          f"max {rr['max_ms']:.1f} ms (fork_server=False); fork / relaunch "
          f"{result['reset_fork_over_relaunch']:.3f}")
    print(f"load average: {load0:.2f} before, {result['machine']['loadavg_1min_after']:.2f} after")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
