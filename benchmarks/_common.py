"""What every benchmark script shares: writing its figures as JSON, and the TORCS learner of the
confirmatory grid with its InvertedPendulum twin."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

#: InvertedPendulum-v5 with another learner's observation and action sizes (``PaddedPendulum``).
PADDED_PENDULUM = "sorl-bench/PaddedPendulum-v0"


def write_json(path: str | Path, res: dict) -> None:
    """Write ``res`` to ``path`` (parents created) and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")


def paired_time_ratio(num: list[tuple[int, float]], den: list[tuple[int, float]],
                      reps: int = 4000, seed: int = 0) -> dict[str, Any]:
    """Time per step of ``num`` over ``den``, from their (steps, seconds) in the same rounds:
    over all rounds (``ratio``), per round, the rounds' median, and a 95% percentile bootstrap
    interval of ``ratio`` with the rounds resampled in pairs (a round's two runs were close in
    time, so a load drift moves both)."""
    a, b = np.asarray(num, float), np.asarray(den, float)
    if a.shape != b.shape or len(a) == 0:
        raise ValueError(f"paired rounds needed, got {len(a)} and {len(b)}")

    def ratio(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x[..., 1].sum(-1) / x[..., 0].sum(-1)) / (y[..., 1].sum(-1) / y[..., 0].sum(-1))

    idx = np.random.default_rng(seed).integers(0, len(a), (reps, len(a)))
    boot = ratio(a[idx], b[idx])
    per = (a[:, 1] / a[:, 0]) / (b[:, 1] / b[:, 0])
    return {"ratio": float(ratio(a, b)), "per_round": per.tolist(),
            "median": float(np.median(per)),
            "ci95": [float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))]}


def confirm_config(variant: str = "ddpg", seed: int = 0) -> dict[str, Any]:
    """The config of one run of the confirmatory grid (experiments/confirm.toml), env_kwargs
    included."""
    from sorl.experiments.plan.grid import load_grid

    runs = [r for r in load_grid("confirm").runs() if r.seed == seed]
    for r in runs:
        if r.variant == variant:
            return r.config
    names = ", ".join(r.variant for r in runs)
    raise SystemExit(f"variant {variant!r}: experiments/confirm.toml has {names}")


class PaddedPendulum(gym.Env):
    """InvertedPendulum-v5 seen through ``obs_dim`` observations (its 4, then zeros) and
    ``act_dim`` actions (the first pushes the cart, in its [-3, 3]; the rest, in [-1, 1], are
    ignored). A learner trained on it has the layer sizes it has on the env it stands in for,
    so its update costs what it costs there and the rest of the step is the pendulum's."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 -- gymnasium's own shape

    def __init__(self, obs_dim: int, act_dim: int):
        if obs_dim < 4 or act_dim < 1:
            raise ValueError(f"PaddedPendulum needs obs_dim >= 4 and act_dim >= 1, got "
                             f"{obs_dim}, {act_dim}")
        self.inner = gym.make("InvertedPendulum-v5")
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64)
        low = np.full(act_dim, -1.0, np.float32)
        high = np.full(act_dim, 1.0, np.float32)
        low[0], high[0] = -3.0, 3.0
        self.action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._pad = np.zeros(obs_dim - 4)

    def _obs(self, o: np.ndarray) -> np.ndarray:
        return np.concatenate([o, self._pad])

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        o, info = self.inner.reset(seed=seed, options=options)
        return self._obs(o), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        o, r, te, tr, info = self.inner.step(np.asarray(action, np.float32)[:1])
        return self._obs(o), float(r), te, tr, info

    def close(self) -> None:
        self.inner.close()


if PADDED_PENDULUM not in gym.registry:  # the spawned workers import this module too
    gym.register(PADDED_PENDULUM, entry_point=PaddedPendulum, max_episode_steps=1000)


def pendulum_twin(config: dict[str, Any], same_shapes: bool = False) -> dict[str, Any]:
    """The same learner (sizes, batch, rates, warm-up, critic) on InvertedPendulum-v5, without
    the TORCS options. Its one action dimension does not fit the lineage noise's three
    per-dimension (theta, mu, sigma) of [steer, accel, brake]: the twin explores with Gaussian
    noise (std 0.2, normalised units) instead, the rest of ``ddpg`` unchanged.

    ``same_shapes``: the pendulum through :class:`PaddedPendulum` with the TORCS env's
    observation and action sizes, so that the learner is the TORCS learner exactly (its lineage
    noise included, one (theta, mu, sigma) per action) and costs what it costs there."""
    c = {k: v for k, v in config.items() if k not in ("env_kwargs", "env")}
    if same_shapes:
        from sorl.api import make_env

        env = make_env(config["env"], **config.get("env_kwargs", {}))  # launches nothing
        shapes = {"obs_dim": env.observation_space.shape[0],
                  "act_dim": env.action_space.shape[0]}
        env.close()
        return {**c, "env": PADDED_PENDULUM, "env_kwargs": shapes}
    c["env"] = "InvertedPendulum-v5"
    if c.get("ddpg", {}).get("noise") == "lineage":
        c["ddpg"] = {**c["ddpg"], "noise": "gaussian", "ou_theta": [0.15], "ou_mu": [0.0],
                     "ou_sigma": [0.2]}
    return c
