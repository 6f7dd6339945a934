"""The host-side agent: one class for every algorithm, a base algorithm composed with a layer
(:mod:`sorl.layer`; the survival layer for ``so-`` algorithms).

The numerical work is pure and jitted (:mod:`sorl.step` over :mod:`sorl.algorithms`); this
class holds what changes between calls (one :class:`~sorl.step.Carry`, the replay, the noise,
the RNGs) so that a checkpoint can restore it exactly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from sorl import seeds
from sorl.algorithms import Algorithm
from sorl.checkpoint import restore_tree
from sorl.config import TrainConfig, validate
from sorl.errors import CheckpointError, ConfigError, EnvError
from sorl.layer import Act, Layer
from sorl.noise import Lineage
from sorl.replay import ReplayBuffer
from sorl.step import NO_LAYER, Carry, Inputs, StepOut, make_step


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


def make_layer(cfg: TrainConfig, algo: Algorithm, obs_dim: int, act_dim: int, low: np.ndarray,
               high: np.ndarray, label: Any = None, avoid: Any = None) -> Layer:  # fmt: skip
    """The layer ``cfg.algo`` names on base algorithm ``algo``: the survival layer for ``so-``
    algorithms, else none. ``label``/``avoid``: a user's f_d(i, n) / f(a) in place of the
    configured one."""
    if cfg.survival_enabled:
        from sorl.survival.layer import SurvivalLayer  # only SO agents import the layer

        return SurvivalLayer(cfg, algo, obs_dim, act_dim, low, high, label, avoid)
    if label is not None or avoid is not None:
        raise ConfigError(f"label/avoid apply to the survival layer; use so-{cfg.algo}")
    return Layer()


class Prepared(NamedTuple):
    """The next step's exploring action, computed in the last update's own compiled call for
    observation ``obs`` (:meth:`Agent.train_step`); :meth:`Agent.explore` takes it."""

    obs: np.ndarray
    packed: Any  # the device result, as the agent's explore call would return it


class EvalPolicy:
    """An agent's policy as an evaluation runs it: ``reset()`` when an episode starts,
    ``act(obs)`` -> (action in the env's units, the step's facts), ``reward(r)`` after each
    step, ``stats()`` the episode's counts when it ends. This one: the deterministic policy."""

    def __init__(self, agent: Agent):
        self.agent = agent

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        return self.agent.act(obs, deterministic=True), {}

    def reward(self, r: float) -> None:
        pass

    def stats(self) -> dict[str, float]:
        return {}


class Agent:
    """A base algorithm (DDPG, TD3, SAC, or any registered one) with its layer, acting in the
    environment's own action units.

    ``act`` is the public policy; ``explore``, ``observe``, ``train_step``, ``begin_episode``
    and ``end_episode`` are what the training loop calls. ``label`` and ``avoid`` (survival
    agents) accept a user callable in place of a name: ``label(i, n)`` returns the labels of
    pairs i of an episode of n steps; ``avoid(a)`` maps a normalised action to another.
    """

    def __init__(self, cfg: TrainConfig, obs_space: gym.Space, act_space: gym.Space,
                 label: Any = None, avoid: Any = None):  # fmt: skip
        validate(cfg)
        self.cfg = cfg
        self.obs_dim, self.act_dim = check_spaces(obs_space, act_space)
        self.low = np.asarray(act_space.low, np.float32)
        self.high = np.asarray(act_space.high, np.float32)
        ac = cfg.algo_config
        self.algo = ac.build(self.obs_dim, self.act_dim)
        self.layer = make_layer(cfg, self.algo, self.obs_dim, self.act_dim, self.low, self.high,
                                label, avoid)  # fmt: skip
        key, k_init = jax.random.split(seeds.key(cfg.seed, seeds.BASE))
        lstate, self._lkey = self.layer.init(cfg.seed)
        draws = self.layer.core.draws
        self.carry = Carry(self.algo.init(k_init), lstate, key, self._lkey if draws else None)
        self.rng = seeds.rng(cfg.seed, seeds.BASE)
        self.noise = ac.make_noise(self.act_dim, self.low, self.high, self.rng)
        # Only the lineage noise pulls the action towards a point; zero pull keeps the others'
        # arithmetic exactly what it was (a + 0 * (mu - a) == a).
        mu = (self.noise.mu if isinstance(self.noise, Lineage)
              else np.zeros(self.act_dim, np.float32))  # fmt: skip
        self._no_pull = np.zeros(self.act_dim, np.float32)
        self._store_unclipped = ac.stores_unclipped()
        self.replay = ReplayBuffer(self.algo.buffer_size, self.obs_dim, self.act_dim)
        self.steps = 0
        self.updates = 0
        self.metrics: dict[str, Any] = {}
        self.step = make_step(self.algo, mu, self.layer.core)
        # the base policy alone, for act(deterministic=False): no layer rating, no layer draws
        self._base_step = self.step if self.layer.core is NO_LAYER else make_step(self.algo, mu)
        self._policy = jax.jit(lambda s, o: self.algo.policy(s, o[None])[0])

    @property
    def state(self) -> Any:
        """The base algorithm's training state (actor, critics, targets, optimisers)."""
        return self.carry.base

    @state.setter
    def state(self, value: Any) -> None:
        self.carry = self.carry._replace(base=value)

    @property
    def eval_modes(self) -> tuple[str, ...]:
        """The ways an evaluation runs this agent (:meth:`eval_policy`): ``"policy"``, the
        deterministic policy, then the layer's (survival agents: ``"gated"``)."""
        return ("policy", *self.layer.eval_modes)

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
        memory of the previous step the agent keeps in ``agent.layer.act_gate`` (``reset()``
        it when an episode starts; ``reward(r)`` gives it each reward, which the paper's d > r
        rule reads); or pass a gate of your own from ``agent.layer.new_gate()``.
        """
        if gate is not False and gate is not None:
            gated = getattr(self.layer, "gated_act", None)
            if gated is None:
                raise ConfigError(f"gate: {self.cfg.algo} has no survival gate; "
                                  f"use so-{self.cfg.algo}")  # fmt: skip
            return gated(self, obs, gate)  # type: ignore[no-any-return]
        obs = np.asarray(obs, np.float32)
        if deterministic:
            return self.to_env(np.asarray(self._policy(self.carry.base.actor, obs)))
        c = self.carry
        x = self._inputs(obs, (), allow_random=False)
        base, packed = self._base_step.explore(Carry(c.base, None, c.key, None), x)
        self.carry = c._replace(key=base.key)
        return self.to_env(StepOut.unpack(packed, self.act_dim).action)

    def eval_policy(self, mode: str = "policy") -> EvalPolicy:
        """The policy of evaluation mode ``mode`` (one of :attr:`eval_modes`)."""
        if mode not in self.eval_modes:
            need = " (a survival agent, so-...)" if mode == "gated" else ""
            raise ConfigError(f"evaluation mode {mode!r} needs another agent{need}; "
                              f"{self.cfg.algo} has {', '.join(self.eval_modes)}")  # fmt: skip
        return EvalPolicy(self) if mode == "policy" else self.layer.eval_policy(self, mode)

    # -- training ------------------------------------------------------------------------------
    def _inputs(self, obs: np.ndarray, layer: Any, allow_random: bool = True) -> Inputs:
        """An exploring step's inputs: the base's noise draws (additive noise, pull towards mu,
        random warm-up action, whether to use it) and the layer's ``layer``."""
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
            scale = self.cfg.algo_config.noise_scale(self.steps)
            noise = self.noise.sample(scale)
            if isinstance(self.noise, Lineage):
                pull = self.noise.pull(scale)
        return Inputs(obs, noise, pull, rand_a, warm, layer)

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

    def explore(self, obs: np.ndarray, prepared: Prepared | None = None) -> Act:
        """The step's exploring action (normalised) and what the layer decided about it.
        ``prepared``: what :meth:`train_step` returned for this ``obs``, whose action it is."""
        obs = _as_obs(obs)
        packed = self._prepared(obs, prepared)
        if packed is None:
            x = self._inputs(obs, self.layer.inputs())
            self.carry, packed = self.step.explore(self.carry, x)
        # the step's one device-to-host copy
        return self.layer.decide(StepOut.unpack(packed, self.act_dim), obs)

    def observe(self, obs: np.ndarray, act: Act | np.ndarray, reward: float,
                next_obs: np.ndarray, terminated: bool, truncated: bool) -> None:  # fmt: skip
        """Record a transition; ``act`` as :meth:`explore` returned it (a bare normalised
        action is taken as executed, proposed and unclipped at once)."""
        if not isinstance(act, Act):
            a = np.asarray(act, np.float32)
            act = Act(a, a, a, {})
        self.replay.add(obs, self._stored_action(act), reward, next_obs, terminated)
        self.steps += 1
        self.layer.observe(obs, act, reward, next_obs, terminated)

    def _stored_action(self, act: Act) -> np.ndarray:
        own = self.layer.stored(act)
        if own is not None:
            return own
        # the proposal, as the base algorithm stores it (before clipping where it stores so)
        return act.raw if self._store_unclipped else self.layer.pair(act)

    def ready(self) -> bool:
        return self.steps >= self.cfg.warmup_steps and self.replay.size >= self.algo.batch_size

    def _sample(self) -> dict[str, np.ndarray]:
        return self.replay.gather(self.replay.sample_indices(self.rng, self.algo.batch_size))

    def train_step(self, next_obs: np.ndarray | None = None) -> Prepared | None:
        """``updates_per_step`` gradient updates once warm-up is over, each with the layer's
        update; ``survival.updates_per_step`` - 1 more of the layer's after them (before
        warm-up: the layer's alone).

        ``next_obs``: the observation the next :meth:`explore` acts on, when the episode goes
        on. Its action is then computed in the same compiled call as the (last) update and
        returned, for the caller to pass to that :meth:`explore`: one dispatch a step instead
        of two, the same random draws in the same order, the same numbers
        (tests/test_fused_step.py). None when no action was computed."""
        extra = self.layer.updates_per_step
        if not self.ready():
            for _ in range(extra):
                self._layer_update()
            return None
        n = self.cfg.updates_per_step
        # A layer's extra updates follow the base's: the next action cannot ride on the last.
        fuse = next_obs is not None and (extra == 0 or (extra == 1 and n == 1))
        prepared = None
        for i in range(n):
            batch = self._sample()  # the base generator's draws first, then the noise's
            if fuse and i == n - 1:
                obs = _as_obs(next_obs)  # type: ignore[arg-type]
                x = self._inputs(obs, self.layer.inputs())
                self.carry, self.metrics, loss, packed = self.step.learn_explore(
                    self.carry, batch, self.layer.batch(), x)  # fmt: skip
                prepared = Prepared(obs, packed)
            else:
                self.carry, self.metrics, loss = self.step.learn(
                    self.carry, batch, self.layer.batch())  # fmt: skip
            self.layer.learned(loss)
            self.updates += 1
        for _ in range(extra - 1):
            self._layer_update()
        return prepared

    def _layer_update(self) -> None:
        lbatch = self.layer.batch()
        if lbatch is not None:
            self.carry, loss = self.step.layer_learn(self.carry, lbatch)
            self.layer.learned(loss)

    def start(self, env: gym.Env) -> None:
        """A new run begins (not a resumed one): the layer's work before the first step (the
        survival layer's pretraining on a dataset, ``survival.pretrain``)."""
        self.layer.start(self, env)

    def begin_episode(self) -> None:
        if self.noise is not None:
            self.noise.reset()
        self.layer.begin_episode()

    def end_episode(
        self, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> dict[str, Any]:
        """Close the episode; returns what the episode log should record."""
        return self.layer.end_episode(terminated, truncated, info)

    def losses(self) -> dict[str, float]:
        """The last update's losses as floats (synchronises with the device)."""
        return {**{k: float(v) for k, v in self.metrics.items()}, **self.layer.losses()}

    # -- what the loop and the records read ----------------------------------------------------
    @property
    def episode_columns(self) -> tuple[str, ...]:
        """The per-episode record's columns of ``progress.csv`` after the episode's own."""
        return (*self.layer.episode_columns, "critic_loss", "actor_loss", *self.layer.loss_columns)

    def run_stats(self, totals: dict[str, float]) -> dict[str, Any]:
        """What a run's summary adds for this agent, from the loop's totals over its episodes
        (``Progress.totals``)."""
        return self.layer.run_stats(totals)

    def since_eval(self) -> dict[str, Any]:
        """What an evaluation's record adds for this agent from the training episodes since the
        last evaluation (the survival layer: D scored as a predictor); it starts the next
        stretch."""
        return self.layer.since_eval()

    # -- persistence ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        c = self.carry
        d = {
            "algo": self.cfg.algo,
            "state": jax.device_get(c.base),
            "key": np.asarray(c.key),
            "rng": self.rng.bit_generator.state,
            "noise": self.noise.state_dict() if self.noise is not None else {},
            "replay": self.replay.state_dict(),
            "steps": self.steps,
            "updates": self.updates,
        }
        if self.layer.name:
            lkey = c.lkey if c.lkey is not None else self._lkey
            d[self.layer.name] = self.layer.state_dict(c.layer, lkey)
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if d["algo"] != self.cfg.algo:
            raise CheckpointError(
                f"checkpoint is for {d['algo']}, not {self.cfg.algo}; "
                f"load it with --algo {d['algo']}"
            )
        base = restore_tree(d["state"], self.carry.base,
                            "checkpoint network shapes differ from the config; "
                            "use the config the checkpoint was written with")  # fmt: skip
        lstate, lkey = self.carry.layer, self._lkey
        if self.layer.name:
            lstate, lkey = self.layer.load_state_dict(d[self.layer.name], self.carry.layer)
            self._lkey = lkey
        self.carry = Carry(base, lstate, jnp.asarray(d["key"]),
                           lkey if self.layer.core.draws else None)  # fmt: skip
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
