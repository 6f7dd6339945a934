"""What every benchmark script shares: writing its figures as JSON, and the TORCS learner of the
confirmatory grid with its InvertedPendulum twin."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_json(path: str | Path, res: dict) -> None:
    """Write ``res`` to ``path`` (parents created) and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")


def confirm_config(variant: str = "ddpg", seed: int = 0) -> dict[str, Any]:
    """The config of one run of the confirmatory grid (experiments/confirm.toml), env_kwargs
    included."""
    from sorl.experiments.grid import load_grid

    runs = [r for r in load_grid("confirm").runs() if r.seed == seed]
    for r in runs:
        if r.variant == variant:
            return r.config
    names = ", ".join(r.variant for r in runs)
    raise SystemExit(f"variant {variant!r}: experiments/confirm.toml has {names}")


def pendulum_twin(config: dict[str, Any]) -> dict[str, Any]:
    """The same learner (sizes, batch, rates, warm-up, critic) on InvertedPendulum-v5, without
    the TORCS options. Its one action dimension does not fit the lineage noise's three
    per-dimension (theta, mu, sigma) of [steer, accel, brake]: the twin explores with Gaussian
    noise (std 0.2, normalised units) instead, the rest of ``ddpg`` unchanged."""
    c = {k: v for k, v in config.items() if k not in ("env_kwargs", "env")}
    c["env"] = "InvertedPendulum-v5"
    if c.get("ddpg", {}).get("noise") == "lineage":
        c["ddpg"] = {**c["ddpg"], "noise": "gaussian", "ou_theta": [0.15], "ou_mu": [0.0],
                     "ou_sigma": [0.2]}
    return c
