"""The lineage-env grid against the first 300 episodes of the confirmatory grid's A and C runs
(docs/results/README.md): per run, whether its evaluations repeat one trajectory, whether it
learned to drive, how far, and how fast it entered the 60 m corner at 931 m from the line.

    .venv/bin/python docs/results/lineage-env-small/compare.py
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from sorl.diagnostics import frozen_since

ROOT = Path(__file__).resolve().parents[1]
H = 300  # the lineage-env grid's episodes
LAP = 2057.0
CORNER = 931.0  # entry of the 60 m-radius left-hander, m from the line (tracks.corners)
DRIVE_M = 500.0  # "learned to drive": an evaluation raced at least this far (past the 1st corner)
KMH_PER_M = 3.6 / 0.022  # reward A per metre at one step per 0.022 s: return ≈ 164 × distance


def _rows(p: Path) -> list[dict]:
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()]


def _corner_speed(trace: Path) -> float | None:
    """Speed (km/h) where a trace first reaches the corner's entry; from positions where the
    trace has no speed (traces logged before issue 24)."""
    t = np.load(trace)
    d = np.where(t["dist"] > LAP - 300, t["dist"] - LAP, t["dist"])
    i = np.nonzero(d >= CORNER)[0]
    if not i.size:
        return None
    k = int(i[0])
    if "speed" in t.files:
        return float(t["speed"][k])
    if k < 5:
        return None
    return float((d[k] - d[k - 5]) / (5 * 0.022) * 3.6)


def run_facts(d: Path) -> dict:
    cfg = tomllib.loads((d / "config.toml").read_text())
    evs = [e for e in _rows(d / "evals.jsonl") if e["episode"] <= H]
    eps = [e for e in _rows(d / "episodes.jsonl") if e["episode"] < H]
    best = max(evs, key=lambda e: e["eval_return"])
    dist = best.get("eval_distance", best["eval_return"] / KMH_PER_M)
    traces = sorted(d.glob("traces/episode-*.npz"))
    traces = [t for t in traces if int(t.stem.split("-")[1]) < H]
    if (d / "traces" / "eval-best.npz").exists():
        traces = [d / "traces" / "eval-best.npz"]
    speeds = [s for t in traces if (s := _corner_speed(t)) is not None]
    return {
        "run": d.name,
        "algo": cfg["algo"],
        "seed": cfg["seed"],
        # the same evaluation 5 times or more in a row at the end, whatever the noise
        "repeats_since": frozen_since(evs, 5, 0),
        "drove": dist >= DRIVE_M,
        "best_m": round(dist),
        "best_return": round(best["eval_return"]),
        "corner_kmh": round(max(speeds)) if speeds else None,
        "crashes": sum(bool(e["terminated"]) for e in eps),
        "steps": eps[-1]["step"] if eps else 0,
    }


def main() -> None:
    lin = sorted((ROOT / "lineage-env-small" / "runs").iterdir())
    conf_ids = json.loads((ROOT / "confirm" / "manifest.json").read_text())["grids"]["confirm"]
    keep = set()
    for name in ("ddpg", "so-ddpg-c"):
        v = conf_ids["variants"][name]
        keep |= set(v["runs"])  # a list of run ids, or a dict keyed by them
    conf = [ROOT / "confirm" / "runs" / r for r in sorted(keep)]
    for label, dirs in (("lineage-env", lin), ("confirm, first 300 episodes", conf)):
        print(f"## {label}")
        for d in dirs:
            if (d / "summary.json").exists() or label.startswith("confirm"):
                print(json.dumps(run_facts(d)))


if __name__ == "__main__":
    main()
