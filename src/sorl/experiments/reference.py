"""Reference returns for the pre-registered targets R*: the proportional lane keeper
(:func:`sorl.envs.torcs.controllers.pcontroller`) driven for one episode of the grid's env.

    python -m sorl.experiments.reference --reward paper-a --steps 3000 --target-kmh 80
    python -m sorl.experiments.reference --setting lineage --reward paper-a --steps 3000

TORCS is deterministic, so one episode per setting is the measurement. The numbers go into the
grid files by hand, once, before any learning run (they are never tuned after results).
"""

from __future__ import annotations

import argparse
import json
from typing import Any


def reference_return(
    env_id: str = "sorl/TorcsLaneKeeping-v0",
    target_kmh: float = 80.0,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Drive one episode with the proportional lane keeper; return, length, survival, distance."""
    from sorl.api import make_env
    from sorl.envs.torcs.controllers import pcontroller

    env = make_env(env_id, **env_kwargs)
    try:
        _obs, info = env.reset(seed=0)
        ret, n, term, trunc = 0.0, 0, False, False
        speeds: list[float] = []
        while not (term or trunc):
            sensors = info.get("sensors") or {}
            _obs, r, term, trunc, info = env.step(pcontroller(sensors, target_kmh))
            ret += float(r)
            n += 1
            speeds.append(float((info.get("sensors") or {}).get("speedX", 0.0)))
        s = info.get("sensors") or {}
        return {
            "env_kwargs": env_kwargs,
            "target_kmh": target_kmh,
            "return": round(ret, 1),
            "length": n,
            "survived": bool(trunc and not term and not info.get("sim_failure")),
            "termination": info.get("termination"),
            "dist_raced_m": round(float(s.get("distRaced", float("nan"))), 1),
            "mean_kmh": round(sum(speeds) / max(1, len(speeds)), 1),
        }
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="sorl/TorcsLaneKeeping-v0")
    p.add_argument("--track", default="road/g-track-1")
    p.add_argument("--reward", default="paper-a")
    p.add_argument("--steps", type=int, default=3000, help="max_episode_steps")
    p.add_argument("--target-kmh", type=float, default=80.0)
    p.add_argument("--setting", choices=("sorl", "lineage"), default="sorl",
                   help="the env's TORCS setting: sorl's defaults, or the lineage's "
                   "(experiments/recipes/torcs-lineage-env.toml)")  # fmt: skip
    ns = p.parse_args(argv)
    extra: dict[str, Any] = {}
    if ns.setting == "lineage":
        from sorl.envs.torcs.env import LINEAGE

        extra = dict(LINEAGE)
    res = reference_return(
        ns.env, ns.target_kmh, track=ns.track, reward=ns.reward, max_episode_steps=ns.steps,
        **extra,
    )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
