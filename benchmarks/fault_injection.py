"""Rerun the fault injection of issue 14; the figures go to docs/fault-injection.md.

    .venv/bin/python benchmarks/fault_injection.py torcs-kills [--kills 100]
        kill -9 the simulator 1-3 s apart during a TORCS SO-DDPG `sorl train`, then Ctrl-C it:
        episodes.jsonl must be contiguous without duplicates, no torcs-bin or temp dir left.
    .venv/bin/python benchmarks/fault_injection.py train-kills [--kills 10]
        kill -9 `sorl train` on InvertedPendulum-v5 and resume it, again and again: evals.jsonl
        must be byte-identical to an uninterrupted run's.
    .venv/bin/python benchmarks/fault_injection.py bad-input
        bad invocations and config files: each refused in one line, exit 2, nothing written.
    .venv/bin/python benchmarks/fault_injection.py fuzz [--datagrams 1000000] [--seconds 240]
        hostile datagrams to the robot (benchmarks/fuzz_robot.py).
    .venv/bin/python benchmarks/fault_injection.py env-restarts [--episodes 2000]
        short env episodes, each a TORCS relaunch: the Python process's memory must stay flat.
    .venv/bin/python benchmarks/fault_injection.py all   (every one of the above)

Each prints its figures and writes them to --out (JSON); exit status 0 when every check passed.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import write_json

from sorl.envs.torcs import procs

SORL = [sys.executable, "-m", "sorl.cli"]
SMALL = ["--ddpg.actor-hidden", "64", "64", "--ddpg.critic-hidden", "64", "64",
         "--survival.hidden", "32", "32",
         "--progress", "false", "--tensorboard", "false"]  # fmt: skip


def _children_named(parent: int, name: str) -> list[int]:
    return [p.pid for p in procs.scan() if p.name == name and p.ppid == parent]


def _torcs_with(path: str) -> list[int]:
    """Live torcs-bin processes whose command line mentions ``path`` (leaks)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if path in (d / "cmdline").read_bytes().decode(errors="replace"):
                    out.append(int(d.name))
            except OSError:
                pass
    return out


def _episodes(rd: Path) -> list[dict[str, Any]]:
    p = rd / "episodes.jsonl"
    return [json.loads(x) for x in p.read_text().splitlines()] if p.exists() else []


# -- kill -9 of the simulator during a TORCS run ------------------------------------------------
def torcs_kills(kills: int, lo: float, hi: float, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    work = Path(tempfile.mkdtemp(prefix="sorl-fi-"))
    tmp = work / "tmp"
    tmp.mkdir()
    rd = work / "run"
    cmd = [*SORL, "train", "--algo", "so-ddpg", "--env", "sorl/TorcsLaneKeeping-v0",
           "--steps", "0", "--episodes", "100000", "--eval-every", "25", "--run-dir", str(rd),
           "--warmup-steps", "500", *SMALL]  # fmt: skip
    env = dict(os.environ, TMPDIR=str(tmp))
    log = open(work / "train.log", "wb")  # noqa: SIM115 -- closed below
    p = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    done = missed = 0
    t0 = time.monotonic()
    try:
        while done < kills and p.poll() is None:
            time.sleep(rng.uniform(lo, hi))
            pids = _children_named(p.pid, "torcs-bin")
            if not pids:
                missed += 1  # between two races: try again at the next tick
                continue
            with contextlib.suppress(ProcessLookupError):
                os.kill(pids[0], signal.SIGKILL)
                done += 1
        time.sleep(3.0)  # training must go on after the last kill
        alive_after = p.poll() is None
        p.send_signal(signal.SIGINT)
        rc = p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        log.close()
    eps = _episodes(rd)
    idx = [e["episode"] for e in eps]
    res = {
        "kills": done, "ticks_between_races": missed, "seconds": round(time.monotonic() - t0, 1),
        "still_training_after_last_kill": alive_after, "exit_status": rc,
        "episodes_logged": len(eps), "contiguous": idx == list(range(len(idx))),
        "duplicates": len(idx) - len(set(idx)),
        "sim_failures": sum(1 for e in eps if e.get("sim_failure")),
        "sim_failure_kinds": sorted({e["sim_failure"] for e in eps if e.get("sim_failure")}),
        "checkpoint": (rd / "checkpoints" / "latest.pkl").exists(),
        "leaked_processes": len(_torcs_with(str(tmp))),
        "leaked_temp_dirs": len(list(tmp.iterdir())),
        "log_tail": (work / "train.log").read_text(errors="replace").strip().splitlines()[-1:],
    }  # fmt: skip
    res["ok"] = bool(
        alive_after and rc == 130 and res["contiguous"] and not res["duplicates"]
        and res["checkpoint"] and not res["leaked_processes"] and not res["leaked_temp_dirs"]
    )  # fmt: skip
    shutil.rmtree(work, ignore_errors=True)
    return res


# -- kill -9 and resume of sorl train ------------------------------------------------------------
def train_kills(kills: int, steps: int, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    work = Path(tempfile.mkdtemp(prefix="sorl-fi-"))
    base = ["train", "--algo", "so-ddpg", "--env", "InvertedPendulum-v5", "--steps", str(steps),
            "--eval-every", "3", "--checkpoint-every", "1", "--warmup-steps", "300",
            "--seed", "3", *SMALL]  # fmt: skip
    t0 = time.monotonic()
    ref = work / "ref"
    subprocess.run([*SORL, *base, "--run-dir", str(ref)], check=True, capture_output=True)
    t_ref = time.monotonic() - t0
    rd = work / "killed"
    cmd = [*SORL, *base, "--run-dir", str(rd)]
    done = progressed = 0
    last_ep = -1
    total = len(_episodes(ref))
    gap = max(1, total // (kills + 1))
    while done < kills:
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        # Killed once a random number of episodes past the last kill, so that N kills fit.
        target = max(last_ep, 0) + rng.randint(max(1, gap // 2), gap + gap // 2)
        while p.poll() is None and len(_episodes(rd)) < target:
            time.sleep(rng.uniform(0.02, 0.2))
        if p.poll() is not None:
            break  # finished before the kill
        p.kill()
        p.wait()
        done += 1
        ep = len(_episodes(rd))
        progressed += ep > last_ep
        last_ep = ep
        cmd = [*SORL, "train", "--resume", str(rd)]
    fin = subprocess.run(cmd, capture_output=True)
    same = (ref / "evals.jsonl").read_bytes() == (rd / "evals.jsonl").read_bytes()
    digest = hashlib.sha256((ref / "evals.jsonl").read_bytes()).hexdigest()[:16]
    res = {
        "kills": done, "kills_after_progress": progressed, "steps": steps,
        "uninterrupted_s": round(t_ref, 1), "final_exit_status": fin.returncode,
        "evals": len((ref / "evals.jsonl").read_text().splitlines()),
        "evals_identical": same, "evals_sha256_16": digest,
        "episodes_identical": [(e["episode"], e["return"]) for e in _episodes(ref)]
        == [(e["episode"], e["return"]) for e in _episodes(rd)],
    }  # fmt: skip
    res["ok"] = bool(same and fin.returncode == 0 and res["episodes_identical"])
    shutil.rmtree(work, ignore_errors=True)
    return res


# -- bad invocations -----------------------------------------------------------------------------
def _bad_cases(d: Path) -> list[tuple[str, list[str]]]:
    (d / "syntax.toml").write_text("algo = [unclosed")
    (d / "unknown.toml").write_text("[ddpg]\nactor_learning_rate = 1e-4\n")
    (d / "latin1.toml").write_bytes(b'env = "caf\xe9"\n')
    (d / "type.toml").write_text('steps = "many"\n')
    (d / "afile").write_text("x")
    t = ["train", "--algo", "ddpg", "--steps", "100"]
    td3, sac = ["train", "--algo", "td3"], ["train", "--algo", "sac"]
    so = ["train", "--algo", "so-ddpg"]
    torcs = ["train", "--env", "sorl/TorcsLaneKeeping-v0", "--steps", "10"]
    return [
        ("unknown algo", ["train", "--algo", "ppo"]),
        ("unknown env", [*t, "--env", "NoSuchEnv-v9"]),
        ("discrete env", [*t, "--env", "CartPole-v1"]),
        ("unknown label", ["train", "--survival.label", "cosine"]),
        ("unknown flag", ["train", "--no-such-flag"]),
        ("unknown command", ["frobnicate"]),
        ("negative steps", ["train", "--steps", "-1"]),
        ("no budget", ["train", "--steps", "0"]),
        ("seed not an int", ["train", "--seed", "abc"]),
        ("seed too large", [*t, "--seed", "99999999999999999999999"]),
        ("negative seed", [*t, "--seed", "-1"]),
        ("negative batch", [*t, "--ddpg.batch-size", "-4"]),
        ("zero buffer", [*t, "--ddpg.buffer-size", "0"]),
        ("14 PiB buffer", [*t, "--ddpg.buffer-size", "1000000000000000"]),
        ("huge survival buffer", [*so, "--steps", "100", "--survival.buffer-size", "10" * 7]),
        ("gamma > 1", [*t, "--ddpg.gamma", "1.5"]),
        ("tau 0", [*t, "--ddpg.tau", "0"]),
        ("lr 0", [*t, "--ddpg.actor-lr", "0"]),
        ("lr nan", [*t, "--ddpg.critic-lr", "nan"]),
        ("hidden 0", [*t, "--ddpg.actor-hidden", "0"]),
        ("ou-sigma length 3 on 1-d", [*t, "--ddpg.ou-sigma", "0.1", "0.2", "0.3"]),
        ("ou-theta length 2 on 1-d", [*t, "--ddpg.ou-theta", "0.1", "0.2"]),
        ("updates-per-step 0", [*t, "--updates-per-step", "0"]),
        ("eval-episodes 0", [*t, "--eval-every", "5", "--eval-episodes", "0"]),
        ("td3 exploration-noise < 0", [*td3, "--td3.exploration-noise", "-0.1"]),
        ("td3 noise-clip < 0", [*td3, "--td3.noise-clip", "-0.5"]),
        ("td3 target-noise < 0", [*td3, "--td3.target-noise", "-0.2"]),
        ("td3 policy-delay 0", [*td3, "--td3.policy-delay", "0"]),
        ("sac init-alpha 0", [*sac, "--sac.init-alpha", "0"]),
        ("sac init-alpha < 0", [*sac, "--sac.init-alpha", "-1"]),
        ("survival threshold < 0", [*so, "--survival.threshold", "-1"]),
        ("brake on a 1-d action", [*so, "--steps", "100", "--survival.avoid", "brake"]),
        ("checkpoint-minutes < 0", [*t, "--checkpoint-minutes", "-1"]),
        ("env-kwargs not KEY=VALUE", [*t, "--env-kwargs", "oops"]),
        ("env-kwargs unknown keyword", [*t, "--env-kwargs", "bogus=1"]),
        ("TORCS reward bogus", [*torcs, "--env-kwargs", 'reward="bogus"']),
        ("TORCS action_mode bogus", [*torcs, "--env-kwargs", 'action_mode="4d"']),
        ("config: bad TOML", [*t, "--config", str(d / "syntax.toml")]),
        ("config: unknown setting", [*t, "--config", str(d / "unknown.toml")]),
        ("config: not UTF-8", [*t, "--config", str(d / "latin1.toml")]),
        ("config: wrong type", [*t, "--config", str(d / "type.toml")]),
        ("config: missing", [*t, "--config", str(d / "missing.toml")]),
        ("config: a directory", [*t, "--config", str(d)]),
        ("run-dir is a file", [*t, "--run-dir", str(d / "afile")]),
        ("run-dir under a file", [*t, "--run-dir", str(d / "afile" / "sub")]),
        ("run-dir uncreatable", [*t, "--run-dir", "/proc/sorl-run"]),
        ("resume: not a run", ["train", "--resume", str(d / "nothing")]),
        ("evaluate: no checkpoint", ["evaluate", str(d / "nothing")]),
        ("evaluate: episodes 0", ["evaluate", str(d), "--episodes", "0"]),
    ]


def bad_input() -> dict[str, Any]:
    from sorl.cli import main

    work = Path(tempfile.mkdtemp(prefix="sorl-fi-"))
    os.chdir(work)  # a default run dir would land here (and count as written)
    cases = _bad_cases(work)
    before = sorted(p.name for p in work.iterdir())
    rows = []
    for name, argv in cases:
        err = io.StringIO()
        exc = None
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = main(argv)
            except BaseException as e:
                rc, exc = None, f"{type(e).__name__}: {e}"
        lines = err.getvalue().strip().splitlines()
        ok = rc == 2 and len(lines) == 1 and exc is None
        rows.append({"case": name, "ok": ok, "rc": rc, "lines": len(lines),
                     "message": exc or (lines[-1] if lines else "")})  # fmt: skip
    after = sorted(p.name for p in work.iterdir())
    shutil.rmtree(work, ignore_errors=True)
    refused = sum(r["ok"] for r in rows)
    return {"cases": len(rows), "refused_in_one_line": refused, "written": after != before,
            "ok": refused == len(rows) and after == before, "rows": rows}  # fmt: skip


# -- env restarts --------------------------------------------------------------------------------
def env_restarts(episodes: int) -> dict[str, Any]:
    from sorl.envs.torcs.controllers import pcontroller
    from sorl.envs.torcs.env import TorcsLaneKeepingEnv

    def rss() -> int:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        return -1

    env = TorcsLaneKeepingEnv(max_episode_steps=20)
    marks = []
    t0 = time.monotonic()
    try:
        for k in range(episodes):
            _, info = env.reset()
            while True:
                _, _, te, tr, info = env.step(pcontroller(info["sensors"]))
                if te or tr:
                    break
            if k in (min(49, episodes - 1), episodes - 1) or k % 500 == 499:
                marks.append((k + 1, rss()))
    finally:
        env.close()
    grow = marks[-1][1] - marks[0][1]
    return {"episodes": episodes, "seconds": round(time.monotonic() - t0, 1),
            "rss_kb": marks, "rss_growth_kb_after_warmup": grow,
            "sim_failures": env.sim_failures, "ok": grow < 20_000}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("what", choices=["torcs-kills", "train-kills", "bad-input", "fuzz",
                                     "env-restarts", "all"])  # fmt: skip
    ap.add_argument("--kills", type=int, default=None, help="torcs-kills 100, train-kills 10")
    ap.add_argument("--interval", type=float, nargs=2, default=(1.0, 3.0), metavar=("LO", "HI"))
    ap.add_argument("--steps", type=int, default=6000, help="train-kills budget")
    ap.add_argument("--datagrams", type=int, default=1_000_000)
    ap.add_argument("--seconds", type=float, default=240.0)
    ap.add_argument("--episodes", type=int, default=2000, help="env-restarts episodes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/out/fault_injection.json")
    a = ap.parse_args()
    todo = ["bad-input", "train-kills", "torcs-kills", "fuzz", "env-restarts"]
    todo = todo if a.what == "all" else [a.what]
    out: dict[str, Any] = {}
    cwd = os.getcwd()
    for what in todo:
        os.chdir(cwd)
        if what == "torcs-kills":
            res = torcs_kills(a.kills or 100, a.interval[0], a.interval[1], a.seed)
        elif what == "train-kills":
            res = train_kills(a.kills or 10, a.steps, a.seed)
        elif what == "bad-input":
            res = bad_input()
        elif what == "fuzz":
            sys.path.insert(0, str(Path(__file__).parent))
            from fuzz_robot import run as fuzz

            res = fuzz(a.datagrams, a.seconds, 4, a.seed)
        else:
            res = env_restarts(a.episodes)
        out[what] = res
        print(f"== {what}: {'ok' if res['ok'] else 'FAILED'}")
        for k, v in res.items():
            if k != "rows":
                print(f"  {k}: {v}")
        for r in res.get("rows", []):
            print(f"  {'ok ' if r['ok'] else 'BAD'} {r['case']}: rc {r['rc']}: {r['message']}")
    os.chdir(cwd)
    write_json(a.out, out)
    return 0 if all(r["ok"] for r in out.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
