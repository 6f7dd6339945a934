"""Generalisation: a converged policy on tracks it never saw (docs/results/confirm/PROTOCOL.md).

Each run that converged (its first evaluation that survived with R*, docs/metrics.md, whether or
not later evaluations confirmed it) is evaluated once per track, with the policy of that first
passing evaluation (``checkpoints/first-pass.pkl``), noise-free and gate-free, and (SO agents)
through its gate, with the run's own env settings but the track; beside it the reference
controller (:func:`sorl.experiments.reference.reference_return`, 80 km/h) on the same track.
The result is ``generalisation.json`` in the run directory, a result file committed with the
run. It needs the run's checkpoint, which is not committed: evaluate on the machine that
trained the run (``sorl reproduce`` does it as a run converges, for grids that name tracks).

    python -m sorl.experiments.generalise RESULTS_OR_RUN_DIR [--tracks T ...] [--force]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from sorl.checkpoint import write_bytes_atomic
from sorl.errors import SorlError
from sorl.experiments.plan.grid import TRACKS

FILE = "generalisation.json"
REFERENCE_KMH = 80.0


class GeneraliseError(SorlError, ValueError):
    """A run directory that holds no complete run."""


def _episode(agent: Any, env: Any, gate: bool) -> dict[str, Any]:
    from sorl.api import evaluate

    ev = evaluate(agent, env, 1, gate=gate, seed=0)
    out = {"return": round(ev["mean_return"], 1), "length": int(ev["mean_length"]),
           "survived": bool(ev["survived"])}
    if gate:
        out["gate_activations"] = int(ev["gate_activations"])
    return out


def policy_checkpoint(run_dir: Path) -> Path:
    """The checkpoint of the policy that converged: the first passing evaluation's; the final
    one for a run trained before that was kept (its final policy passed its confirmation)."""
    from sorl.training.records import CKPT, FIRST_PASS

    first = run_dir / FIRST_PASS
    try:
        passed = json.loads((run_dir / "summary.json").read_text()).get("first_pass_episode")
    except (OSError, ValueError):
        passed = None
    # a run that recorded its first pass needs that checkpoint, never the final one instead
    return first if first.exists() or passed is not None else run_dir / CKPT


def evaluate_run(run_dir: Path, tracks: tuple[str, ...] = TRACKS) -> dict[str, Any]:
    """Evaluate ``run_dir``'s converged policy (:func:`policy_checkpoint`) on ``tracks``; write
    and return :data:`FILE`."""
    from sorl.api import agent_from_checkpoint, make_env
    from sorl.checkpoint import load as load_checkpoint
    from sorl.envs.torcs.tracks import resolve_track
    from sorl.experiments.reference import reference_return

    for t in tracks:
        resolve_track(t)  # an unknown track fails before anything runs
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        raise GeneraliseError(f"{run_dir} has no readable summary.json: not a complete run; "
                              "pass the directory of a run that finished") from None
    payload = load_checkpoint(policy_checkpoint(run_dir))
    agent = agent_from_checkpoint(payload)
    cfg = agent.cfg
    rows: list[dict[str, Any]] = []
    for t in tracks:
        kwargs = {**cfg.env_kwargs, "track": t}
        env = make_env(cfg.env, **kwargs)
        try:
            row: dict[str, Any] = {"track": t}
            for mode in agent.eval_modes:  # "policy", and "gated" for SO agents
                row[mode] = _episode(agent, env, gate=mode == "gated")
        finally:
            env.close()
        ref = reference_return(cfg.env, REFERENCE_KMH, **kwargs)
        row["reference"] = {k: ref[k] for k in ("return", "length", "survived")}
        row["return_over_reference"] = (
            round(row["policy"]["return"] / ref["return"], 4) if ref["return"] else None)
        rows.append(row)
    n = len(rows)
    out = {
        "run_id": run_dir.name,
        "stop_reason": summary.get("stop_reason"),
        "episodes": summary.get("episodes"),
        # the training episodes behind the policy evaluated (its checkpoint's)
        "policy_episode": payload["progress"]["episode"],
        "reference_kmh": REFERENCE_KMH,
        "tracks": rows,
        "survived_fraction": sum(r["policy"]["survived"] for r in rows) / n,
    }
    if "gated" in agent.eval_modes:
        out["survived_fraction_gated"] = sum(r["gated"]["survived"] for r in rows) / n
    write_bytes_atomic(run_dir / FILE, (json.dumps(out, indent=2) + "\n").encode())
    return out


def converged(summary: dict[str, Any]) -> bool:
    """A run's ``summary.json`` says it converged: confirmed, or passed once (then trained on)."""
    return summary.get("stop_reason") == "converged" or (
        summary.get("first_pass_episode") is not None)


def converged_runs(path: Path) -> list[Path]:
    """The run directories under ``path`` (a results directory or one run) whose run converged."""
    dirs = [path] if (path / "summary.json").exists() else sorted((path / "runs").glob("*"))
    out = []
    for d in dirs:
        try:
            s = json.loads((d / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        if converged(s):
            out.append(d)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("path", type=Path, help="a results directory, or one run's directory")
    p.add_argument("--tracks", nargs="+", default=list(TRACKS))
    p.add_argument("--force", action="store_true", help="evaluate again runs that have the file")
    ns = p.parse_args(argv)
    try:
        runs = converged_runs(ns.path)
        if not runs:
            print(f"no converged run under {ns.path}")
        for d in runs:
            if (d / FILE).exists() and not ns.force:
                print(f"{d.name}: {FILE} already there (--force to redo)")
                continue
            if not policy_checkpoint(d).exists():
                print(f"{d.name}: no checkpoint on this machine (it stays on the machine that "
                      "trained the run); not evaluated")
                continue
            res = evaluate_run(d, tuple(ns.tracks))
            print(f"{d.name}: survived {res['survived_fraction']:.0%} of {len(ns.tracks)} tracks")
    except (SorlError, ValueError) as e:  # ValueError: an unknown track, with the list
        print(f"sorl generalise: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
