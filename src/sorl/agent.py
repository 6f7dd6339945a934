"""The host-side agent: a base algorithm's state, exploration noise, replay buffer and RNGs.

The numerical work is pure and jitted (``sorl.agents``); this class holds what changes between
calls so that a checkpoint can restore it exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from sorl.agents import make_algorithm
from sorl.config import DDPGConfig, TD3Config, TrainConfig, validate
from sorl.errors import CheckpointError, ConfigError, EnvError
from sorl.noise import Gaussian, Lineage, OrnsteinUhlenbeck
from sorl.replay import ReplayBuffer
from sorl.xla import donating_jit


def check_spaces(obs_space: gym.Space, act_space: gym.Space) -> tuple[int, int]:
    """Observation and action sizes, or an :class:`EnvError` naming what is unsupported."""
    if not isinstance(act_space, gym.spaces.Box):
        raise EnvError(
            f"action space {act_space} is not continuous; sorl needs a gymnasium Box action space"
            " (use a discretisation-free environment)"
        )
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise EnvError(
            f"observation space {obs_space} is not a flat Box; wrap the env with "
            "gymnasium.wrappers.FlattenObservation"
        )
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise EnvError("the action space must be bounded (finite low and high)")
    return int(obs_space.shape[0]), int(act_space.shape[0])


def _as_obs(obs: np.ndarray) -> np.ndarray:
    """``obs`` as float32, the same object when it already is."""
    return obs if isinstance(obs, np.ndarray) and obs.dtype == np.float32 else np.asarray(
        obs, np.float32)


class Prepared(NamedTuple):
    """The next step's exploring action, computed in the last update's own compiled call for
    observation ``obs`` (:meth:`Agent.train_step`); :meth:`Agent.explore` takes it."""

    obs: np.ndarray
    packed: Any  # the device result, as the agent's explore call would return it


class EvalPolicy:
    """An agent's policy as an evaluation runs it: ``reset()`` when an episode starts,
    ``act(obs)`` -> (action in the env's units, the step's gate facts), ``reward(r)`` after
    each step. This one: the deterministic policy, no gate."""

    def __init__(self, agent: Agent):
        self.agent = agent

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        return self.agent.act(obs, deterministic=True), {}

    def reward(self, r: float) -> None:
        pass


class Agent:
    """A base agent (DDPG, TD3 or SAC) acting in the environment's own action units.

    ``act`` is the public policy; ``explore``, ``observe``, ``train_step``, ``end_episode`` are
    what the training loop calls.
    """

    survival = False

    def __init__(self, cfg: TrainConfig, obs_space: gym.Space, act_space: gym.Space):
        validate(cfg)
        self.cfg = cfg
        self.obs_dim, self.act_dim = check_spaces(obs_space, act_space)
        self.low = np.asarray(act_space.low, np.float32)
        self.high = np.asarray(act_space.high, np.float32)
        self.algo = make_algorithm(cfg, self.obs_dim, self.act_dim)
        key, k_init = jax.random.split(jax.random.PRNGKey(cfg.seed))
        self.key = key
        self.state = self.algo.init(k_init)
        self.rng = np.random.Generator(np.random.PCG64(cfg.seed))
        self.noise = self._make_noise()
        # Only the lineage noise pulls the action towards a point; zero pull keeps the others'
        # arithmetic exactly what it was (a + 0 * (mu - a) == a).
        self._mu = (
            self.noise.mu if isinstance(self.noise, Lineage) else np.zeros(self.act_dim, np.float32)
        )
        self._no_pull = np.zeros(self.act_dim, np.float32)
        self._store_unclipped = isinstance(cfg.algo_config, DDPGConfig) and bool(
            cfg.algo_config.store_unclipped
        )
        self._raw: np.ndarray | None = None
        self.replay = ReplayBuffer(self.algo.buffer_size, self.obs_dim, self.act_dim)
        self.steps = 0
        self.updates = 0
        self.metrics: dict[str, Any] = {}

        algo = self.algo
        mu = jnp.asarray(self._mu)

        def explore_core(
            params: Any, obs: jax.Array, noise: jax.Array, pull: jax.Array, rand_a: jax.Array,
            use_rand: jax.Array, key: jax.Array,
        ) -> tuple[jax.Array, jax.Array, jax.Array]:
            """(exploring action in the box, the same before the clip, the new key)."""
            key, k = jax.random.split(key)
            p = algo.act(params, obs[None], k)[0]
            raw = jnp.where(use_rand, rand_a, p + pull * (mu - p) + noise)
            return jnp.clip(raw, -1.0, 1.0), raw, key

        def update_core(state: Any, batch: dict, key: jax.Array) -> tuple[Any, dict, jax.Array]:
            key, k = jax.random.split(key)
            state, m = algo.update(state, batch, k)
            return state, m, key

        def explore_fn(*args: Any) -> tuple[jax.Array, jax.Array]:
            """[action, raw] as one vector (one device-to-host copy), and the new key."""
            a, raw, key = explore_core(*args)
            return jnp.concatenate([a, raw]), key

        def update_explore_fn(
            state: Any, batch: dict, key: jax.Array, obs: jax.Array, noise: jax.Array,
            pull: jax.Array, rand_a: jax.Array, use_rand: jax.Array,
        ) -> tuple[Any, dict, jax.Array, jax.Array]:
            """An update, then the next step's exploring action from the updated actor: the two
            calls of a step as one program."""
            state, m, key = update_core(state, batch, key)
            packed, key = explore_fn(state.actor, obs, noise, pull, rand_a, use_rand, key)
            return state, m, key, packed

        #: the pure exploring action and update that the survival layer builds on
        self.explore_core, self.update_core = explore_core, update_core
        self._explore = jax.jit(explore_fn)
        # the old training state is dead after an update: let XLA reuse its buffers
        self._update = donating_jit(update_core, (0,))
        self._update_explore = donating_jit(update_explore_fn, (0,))
        self._policy = jax.jit(lambda s, o: algo.policy(s, o[None])[0])

    def _make_noise(self) -> OrnsteinUhlenbeck | Gaussian | None:
        c = self.cfg.algo_config
        if isinstance(c, DDPGConfig):
            if c.noise == "ou":
                return OrnsteinUhlenbeck(self.act_dim, c.ou_theta, c.ou_mu, c.ou_sigma, self.rng)
            if c.noise == "lineage":
                return Lineage(
                    self.act_dim, c.ou_theta, c.ou_mu, c.ou_sigma, self.low, self.high, self.rng
                )
            return Gaussian(self.act_dim, c.ou_sigma, self.rng)
        if isinstance(c, TD3Config):
            return Gaussian(self.act_dim, c.exploration_noise, self.rng)
        return None  # SAC samples from its own policy

    # -- units ---------------------------------------------------------------------------------
    def to_env(self, a: np.ndarray) -> np.ndarray:
        """Normalised action in [-1, 1]^k to the environment's Box units."""
        return (self.low + (np.asarray(a, np.float32) + 1.0) * 0.5 * (self.high - self.low)).astype(
            np.float32
        )

    def to_norm(self, a: np.ndarray) -> np.ndarray:
        return (2.0 * (np.asarray(a, np.float32) - self.low) / (self.high - self.low) - 1.0).astype(
            np.float32
        )

    # -- public policy -------------------------------------------------------------------------
    def act(self, obs: np.ndarray, deterministic: bool = True, gate: Any = False) -> np.ndarray:
        """The policy's action for ``obs`` in the environment's units.

        ``gate`` (SO agents): ``True`` acts deterministically through the survival gate, whose
        memory of the previous step the agent keeps in ``agent.act_gate`` (``reset()`` it when an
        episode starts; ``reward(r)`` gives it each reward, which the paper's d > r rule reads);
        or pass a gate of your own from ``agent.new_gate()``.
        """
        if gate is not False and gate is not None:
            raise ConfigError(f"gate: {self.cfg.algo} has no survival gate; "
                              f"use so-{self.cfg.algo}")  # fmt: skip
        obs = np.asarray(obs, np.float32)
        if deterministic:
            a = np.asarray(self._policy(self.state.actor, obs))
        else:
            a = self._explore_norm(obs, allow_random=False)
        return self.to_env(a)

    # -- what evaluations and the loop read ----------------------------------------------------
    #: The ways an evaluation runs this agent (:meth:`eval_policy`): ``"policy"``, the
    #: deterministic policy; survival agents add ``"gated"``, through the survival gate.
    eval_modes: tuple[str, ...] = ("policy",)

    def eval_policy(self, mode: str = "policy") -> EvalPolicy:
        """The policy of evaluation mode ``mode`` (one of :attr:`eval_modes`)."""
        if mode not in self.eval_modes:
            need = " (a survival agent, so-...)" if mode == "gated" else ""
            raise ConfigError(f"evaluation mode {mode!r} needs another agent{need}; "
                              f"{self.cfg.algo} has {', '.join(self.eval_modes)}")  # fmt: skip
        return EvalPolicy(self)

    def run_stats(self, totals: Mapping[str, Any]) -> dict[str, Any]:
        """What a run's summary adds for this agent, from the loop's totals over its episodes
        (``sorl.training.records.Progress``); nothing for a base agent."""
        return {}

    def since_eval(self) -> dict[str, Any]:
        """What an evaluation's record adds for this agent from the training episodes since the
        last evaluation (the survival layer: D scored as a predictor); it starts the next
        stretch. Nothing for a base agent."""
        return {}

    # -- training ------------------------------------------------------------------------------
    def _explore_inputs(
        self, allow_random: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """(additive noise, pull towards mu, random warm-up action, whether to use it)."""
        warm = allow_random and self.steps < self.cfg.warmup_steps
        rand_a = (
            self.rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)
            if warm
            else (np.zeros(self.act_dim, np.float32))
        )
        pull = self._no_pull
        if self.noise is None or warm:
            noise = np.zeros(self.act_dim, np.float32)
        else:
            scale = self._noise_scale()
            noise = self.noise.sample(scale)
            if isinstance(self.noise, Lineage):
                pull = self.noise.pull(scale)
        return noise, pull, rand_a, warm

    def _noise_scale(self) -> float:
        c = self.cfg.algo_config
        decay = getattr(c, "noise_decay_steps", 0)
        if decay <= 0:
            return 1.0
        return max(0.0, 1.0 - self.steps / decay)

    def _prepared(self, obs: np.ndarray, prepared: Prepared | None) -> Any:
        """The packed action of ``prepared``, which must be for ``obs``; None without one."""
        if prepared is None:
            return None
        # equal values are the same inputs (a float64 next_obs is converted twice)
        if prepared.obs is obs or np.array_equal(prepared.obs, obs):
            return prepared.packed
        raise RuntimeError(
            "explore() got another observation than the one train_step() prepared its action "
            "for; pass explore() what train_step(next_obs) returned only with that next_obs"
        )

    def _explore_norm(self, obs: np.ndarray, allow_random: bool = True,
                      prepared: Prepared | None = None) -> np.ndarray:  # fmt: skip
        packed = self._prepared(obs, prepared)
        if packed is None:
            noise, pull, rand_a, warm = self._explore_inputs(allow_random)
            packed, self.key = self._explore(
                self.state.actor, obs, noise, pull, rand_a, warm, self.key
            )
        a, self._raw = np.split(np.asarray(packed), 2)
        return a

    @property
    def raw_action(self) -> np.ndarray | None:
        """The last exploring action before any clip (normalised units; noise included)."""
        return self._raw

    def explore(self, obs: np.ndarray, prepared: Prepared | None = None
                ) -> tuple[np.ndarray, dict[str, Any]]:  # fmt: skip
        """Exploring action (normalised) to execute, and per-step gate facts (none here).
        ``prepared``: what :meth:`train_step` returned for this ``obs``, whose action it is."""
        return self._explore_norm(_as_obs(obs), prepared=prepared), {}

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Record a transition (``action`` normalised, as returned by ``explore``)."""
        self.replay.add(obs, self._stored_action(action), reward, next_obs, terminated)
        self.steps += 1

    def _stored_action(self, executed: np.ndarray) -> np.ndarray:
        if self._store_unclipped and self._raw is not None:
            return self._raw
        return executed

    def ready(self) -> bool:
        return self.steps >= self.cfg.warmup_steps and self.replay.size >= self.algo.batch_size

    def _sample(self) -> dict[str, np.ndarray]:
        return self.replay.gather(self.replay.sample_indices(self.rng, self.algo.batch_size))

    def train_step(self, next_obs: np.ndarray | None = None) -> Prepared | None:
        """``updates_per_step`` gradient updates, once warm-up is over.

        ``next_obs``: the observation the next :meth:`explore` acts on, when the episode goes
        on. Its action is then computed in the same compiled call as the (last) update and
        returned, for the caller to pass to that :meth:`explore`: one dispatch a step instead
        of two, the same random draws in the same order, the same numbers
        (tests/test_fused_step.py). None when no action was computed."""
        if not self.ready():
            return None
        prepared = None
        n = self.cfg.updates_per_step
        for i in range(n):
            batch = self._sample()
            if next_obs is not None and i == n - 1:
                obs = _as_obs(next_obs)
                noise, pull, rand_a, warm = self._explore_inputs()
                self.state, self.metrics, self.key, packed = self._update_explore(
                    self.state, batch, self.key, obs, noise, pull, rand_a, warm
                )
                prepared = Prepared(obs, packed)
            else:
                self.state, self.metrics, self.key = self._update(self.state, batch, self.key)
            self.updates += 1
        return prepared

    def begin_episode(self) -> None:
        if self.noise is not None:
            self.noise.reset()

    def end_episode(
        self, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> dict[str, Any]:
        """Close the episode; returns what the episode log should record."""
        return {}

    def losses(self) -> dict[str, float]:
        """The last update's losses as floats (synchronises with the device)."""
        return {k: float(v) for k, v in self.metrics.items()}

    # -- persistence ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "algo": self.cfg.algo,
            "state": jax.device_get(self.state),
            "key": np.asarray(self.key),
            "rng": self.rng.bit_generator.state,
            "noise": self.noise.state_dict() if self.noise is not None else {},
            "replay": self.replay.state_dict(),
            "steps": self.steps,
            "updates": self.updates,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if d["algo"] != self.cfg.algo:
            raise CheckpointError(
                f"checkpoint is for {d['algo']}, not {self.cfg.algo}; "
                f"load it with --algo {d['algo']}"
            )
        treedef = jax.tree.structure(self.state)
        leaves = jax.tree.leaves(d["state"])
        if len(leaves) != treedef.num_leaves:
            raise CheckpointError(
                "checkpoint network shapes differ from the config; "
                "use the config the checkpoint was written with"
            )
        self.state = jax.tree.unflatten(treedef, [jnp.asarray(x) for x in leaves])
        self.key = jnp.asarray(d["key"])
        self.rng.bit_generator.state = d["rng"]
        if self.noise is not None:
            self.noise.load_state_dict(d["noise"])
        self.replay.load_state_dict(d["replay"])
        self.steps = int(d["steps"])
        self.updates = int(d["updates"])

    def save(self, path: str | Path) -> None:
        """Write config and full state to ``path`` atomically (see :func:`sorl.checkpoint.save`)."""
        from sorl.checkpoint import save

        save(
            path,
            {
                "config": self.cfg,
                "agent": self.state_dict(),
                "spaces": (self.obs_dim, self.low, self.high),
            },
        )

    @staticmethod
    def payload_spaces(payload: dict[str, Any]) -> tuple[gym.spaces.Box, gym.spaces.Box]:
        obs_dim, low, high = payload["spaces"]
        obs = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        return obs, gym.spaces.Box(low, high, dtype=np.float32)
