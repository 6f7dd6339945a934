"""Base algorithms: DDPG, TD3, SAC as pure functional JAX."""

from __future__ import annotations

from sorl.agents.base import Algorithm
from sorl.config import TrainConfig
from sorl.errors import ConfigError


def make_algorithm(cfg: TrainConfig, obs_dim: int, act_dim: int) -> Algorithm:
    """The base algorithm named by ``cfg.algo`` (an ``so-`` prefix is the survival layer's)."""
    from sorl.agents import ddpg, sac, td3

    makers = {"ddpg": ddpg.make, "td3": td3.make, "sac": sac.make}
    try:
        maker = makers[cfg.base_algo]
    except KeyError:
        raise ConfigError(
            f"unknown algorithm {cfg.algo!r}; choose one of ddpg, td3, sac, so-ddpg, so-td3, so-sac"
        ) from None
    return maker(cfg.algo_config, obs_dim, act_dim)


__all__ = ["Algorithm", "make_algorithm"]
