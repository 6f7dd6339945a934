"""Dataclass configurations: one per algorithm, the survival layer, and the run.

Every field is settable from the command line (``--ddpg.actor-lr 1e-4``) and from a TOML file
(``[ddpg] actor_lr = 1e-4``); :func:`validate` rejects bad values with a :class:`ConfigError`
that names the fix.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import tomli_w

from sorl.algorithms import ALGORITHMS, REGISTRY, OffPolicyConfig
from sorl.errors import ConfigError
from sorl.survival.avoid import REGISTRY as _AVOIDANCES

#: Every algorithm name: the registered base algorithms, then their survival-oriented versions.
ALGOS: tuple[str, ...] = (*ALGORITHMS, *(f"so-{a}" for a in ALGORITHMS))
Algo = Literal[ALGOS]  # type: ignore[valid-type]


@dataclass
class SurvivalConfig:
    """The survival layer (NA function, labels, gate, avoidance) of Ye et al. 2017."""

    label: Literal["gaussian", "step", "ramp"] = "gaussian"
    """Shape f_d(i, n) of the danger labels of an episode that ended early."""
    survived: Literal["zero", "skip"] = "zero"
    """Pairs of an episode that reached the max-allowed step: labelled 0 (zero) or not stored."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the NA (danger) network D(s, a)."""
    lr: float = 1e-3
    """Adam learning rate of D."""
    loss: Literal["mse", "bce"] = "mse"
    """Loss of D against its labels: squared error (mse) or binary cross-entropy (bce)."""
    batch_size: int = 64
    """Labelled pairs per update of D."""
    buffer_size: int = 100_000
    """Capacity of the labelled-pair buffer of D, in pairs."""
    updates_per_step: int = 1
    """Updates of D per environment step."""
    gate: Literal["paper", "threshold", "both"] = "paper"
    """When the agent is in danger: paper (d > previous reward), threshold (d > threshold), both."""
    threshold: float = 0.5
    """Danger threshold of the threshold and both gates, >= 0 (above 1 the gate never fires)."""
    gate_reward: Literal["raw", "scaled", "tanh"] = "raw"
    """The previous reward as the paper and both gates compare it with d in [0, 1]: raw (as the
    env returns it, the paper's rule), scaled (r / gate_reward_scale) or tanh
    (tanh(r / gate_reward_scale))."""
    gate_reward_scale: float = 300.0
    """Divisor of scaled and tanh gate_reward (300: the observation's speed scale in km/h; 70:
    reward B's tanh)."""
    gate_on: Literal["previous", "proposed"] = "previous"
    """Which pair d rates: previous, D(s_t-1, a_t-1) as in the paper; proposed, D(s_t, a_t)."""
    avoid: Literal[tuple(_AVOIDANCES)] = "paper"  # type: ignore[valid-type]
    """Action executed when the gate fires: paper (f(a) = -a in the env's units, clipped to the
    action box: on TORCS -steer, no throttle, no brake), reflect (about the box centre: -a in
    normalised units; negate is its old name), brake (keep steering, cut the throttle),
    min-danger (the candidate of least D), or recovery (a recovery actor trained to minimise
    D(s, .); sorl's addition)."""
    brake_throttle_dims: tuple[int, ...] = (1,)
    """brake avoidance: action dimensions set to their lowest value (the throttle)."""
    brake_dims: tuple[int, ...] = ()
    """brake avoidance: action dimensions set to brake_value (the brake)."""
    brake_value: float = 0.5
    """brake avoidance: brake pressure as a fraction of its range (0 released, 1 full)."""
    min_danger_candidates: int = 16
    """min-danger avoidance: candidates rated (the proposal, its negation, perturbations)."""
    min_danger_sigma: float = 0.3
    """min-danger avoidance: std of the perturbations, in normalised action units."""
    store: Literal["executed", "proposed"] = "executed"
    """Action entering the replay buffer: the executed one (paper) or the proposed one."""
    min_terminations: int = 1
    """The gate stays off until D has been trained on this many labelled early terminations."""
    danger: Literal["labels", "td"] = "labels"
    """How D learns: labels (the paper's: supervised on f_d(i, n) of the pairs of early-ended
    episodes) or td (sorl's addition: the discounted probability that the episode ends early,
    by temporal difference on every transition, BCE on the sigmoid's logit; docs/survival.md)."""
    gamma_danger: float = 0.99
    """td: discount of D's target term' + (1 - term') gamma_danger D_target(s', a'); a horizon
    of ~1 / (1 - gamma_danger) steps (0.99: 100 steps, 2 s on TORCS: a braking distance)."""
    danger_policy: Literal["task", "gated"] = "task"
    """td: the policy D's target follows from s': task (the base algorithm's deterministic
    policy) or gated (the layer as it acts: the recovery actor where D_target of the task's
    action passes the threshold; needs avoid = recovery and gate = threshold)."""
    danger_prior: float = 0.5
    """td: D's output before it has learned (its last bias is logit(danger_prior)); 0.5 is an
    untrained sigmoid's. A TD critic contracts toward a safe state's ~0 by (1 - gamma_danger)
    per sweep, so with 0.99 a start of 0.5 is still ~0.4 after thousands of updates."""
    not_failures: tuple[str, ...] = ()
    """Early terminations that are not failures for D: those whose info["termination"] is one
    of these (TORCS: "stuck"; a car that stops has not crashed). The base algorithm still sees
    the episode end; D is neither taught them nor scored on them."""
    danger_tau: float = 0.005
    """td: update rate of D's target network per update of D (Polyak), in (0, 1]."""
    failure_fraction: float = 0.0
    """td: fraction of each minibatch of D drawn from the transitions that ended in a failure
    (Recovery RL oversamples them; 0: uniform over D's transitions)."""
    recovery_hidden: tuple[int, ...] = (64, 64)
    """recovery avoidance: hidden layer sizes of the recovery actor, which minimises D(s, .)."""
    recovery_lr: float = 1e-3
    """recovery avoidance: Adam learning rate of the recovery actor."""
    pretrain: str = ""
    """A dataset (sorl collect --out PATH) that D (and the recovery actor) learn from before the
    first online step: its transitions join D's (td) or its episodes are labelled (labels).
    Written first with pretrain_policy when absent. Empty: none."""
    pretrain_steps: int = 0
    """Updates of D (and the recovery actor) on the pretraining data before the first step."""
    pretrain_policy: Literal["random", "pcontroller", "checkpoint"] = "random"
    """The policy that writes the pretraining dataset when it is absent (sorl collect --policy)."""
    pretrain_episodes: int = 50
    """Episodes of the pretraining dataset written when it is absent."""


@dataclass
class RunSettings:
    """A run's own settings (:class:`TrainConfig` adds a section per algorithm and the
    survival layer's)."""

    algo: Algo = "so-ddpg"
    """Algorithm: ddpg, td3, sac, or its survival-oriented version so-ddpg, so-td3, so-sac."""
    env: str = "InvertedPendulum-v5"
    """Gymnasium environment id with a Box action space (e.g. sorl/TorcsLaneKeeping-v0)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for gymnasium.make, as a TOML table or KEY=VALUE on the command line."""
    seed: int = 0
    """Seed of the networks, the noise, replay sampling and the episode resets."""
    steps: int = 50_000
    """Budget in environment steps (0: none); training stops at the first budget reached."""
    episodes: int = 0
    """Budget in episodes (0: none); training stops at the first budget reached."""
    run_dir: str = ""
    """Directory of the run's logs and checkpoints (empty: a new one under runs/)."""
    warmup_steps: int = 1_000
    """Environment steps of uniform random actions before the first update."""
    updates_per_step: int = 1
    """Gradient updates of the base algorithm per environment step."""
    eval_every: int = 10
    """Evaluate (no noise, no gate, and gated for SO agents) every this many episodes (0: never)."""
    eval_episodes: int = 1
    """Episodes per evaluation."""
    checkpoint_every: int = 10
    """Write checkpoints/latest.pkl every this many episodes (and always at the end, on Ctrl-C)."""
    checkpoint_minutes: float = 10.0
    """Also checkpoint at the first episode end this many minutes after the last one (0: off)."""
    stop_at_unix: float = 0.0
    """Stop cleanly at the first episode end after this Unix time (s), with a checkpoint and
    without a summary, so the run is resumable (0: never). Set by sorl reproduce --time-budget."""
    stop_after_evals: int = 0
    """Stop once this many consecutive evaluations survived with stop_return or more (0: never)."""
    stop_return: float = math.inf
    """Evaluation return that counts toward stop_after_evals."""
    tensorboard: bool = True
    """Write TensorBoard scalars to RUN_DIR/tb."""
    progress: bool = True
    """Show a live progress bar when stdout is a terminal (false: plain log lines instead)."""
    log_every_s: float = 30.0
    """Without a bar (not a terminal, or progress false): a plain status line every this many
    seconds, in s (0: none)."""
    trace_every: int = 0
    """Write a per-step trace (position, speed, actions, danger, gate) of every K-th episode to
    traces/, and of the best evaluation so far to traces/eval-best.npz (0: off)."""
    frozen_evals: int = 5
    """A run is marked frozen once this many consecutive evaluations after the end of its
    exploration noise drive the same actions, and collapsed once this many drive the same
    saturated actions whatever the noise (0: never marked)."""
    eval_marks: tuple[int, ...] = ()
    """Steps at which evaluations also record their return and whether the car was still going
    (the endpoints of a shorter max-allowed step), e.g. 1000 2000."""

    @property
    def base_algo(self) -> str:
        return self.algo.removeprefix("so-")

    @property
    def survival_enabled(self) -> bool:
        return self.algo.startswith("so-")

    @property
    def algo_config(self) -> OffPolicyConfig:
        """The settings of the base algorithm (``cfg.ddpg`` for so-ddpg)."""
        out: OffPolicyConfig = getattr(self, self.base_algo)
        return out


def _train_config() -> type[RunSettings]:
    """:class:`RunSettings` plus a section per registered algorithm and ``survival``: the
    ``[ddpg]`` table of a TOML file, the ``--ddpg.`` options, ``cfg.ddpg``."""
    sections = [(n, c, field(default_factory=c)) for n, c in REGISTRY.items()]
    cls = dataclasses.make_dataclass(
        "TrainConfig",
        [*sections, ("survival", SurvivalConfig, field(default_factory=SurvivalConfig))],
        bases=(RunSettings,),
    )
    cls.__module__ = __name__  # pickled configs name sorl.config.TrainConfig
    cls.__doc__ = "One training run: algorithm, environment, budget, evaluation and bookkeeping."
    return cls


if typing.TYPE_CHECKING:

    class TrainConfig(RunSettings):
        survival: SurvivalConfig

        def __getattr__(self, name: str) -> Any: ...  # an algorithm's section, cfg.ddpg

else:
    TrainConfig = _train_config()



def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of dataclass ``cls`` (``--help`` reads them: the help
    cannot drift from the code); one line each, whitespace collapsed."""
    import ast
    import inspect
    import itertools
    import textwrap

    out: dict[str, str] = {}
    # base classes first: a subclass that redeclares a field to change its default keeps the
    # base's text unless it writes its own
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # made by make_dataclass: no source of its own
            continue
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                out[node.target.id] = " ".join(nxt.value.value.split())
    return out


def coerce(value: Any, tp: Any, name: str) -> Any:
    """Convert ``value`` (from TOML or a CLI string) to the annotated type ``tp``."""
    origin = get_origin(tp)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(
                f"{name}: unknown value {value!r}; choose one of {', '.join(choices)}"
            )
        return value
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() in ("none", "")):
            return None
        return coerce(value, args[0], name)
    if origin is tuple:
        inner = get_args(tp)[0]
        if isinstance(value, str):
            value = [v for v in value.replace(",", " ").split() if v]
        if not isinstance(value, (list, tuple)):
            value = [value]
        return tuple(coerce(v, inner, name) for v in value)
    if origin is dict or tp is dict:
        if isinstance(value, dict):
            return dict(value)
        raise ConfigError(f"{name}: expected a table of KEY=VALUE, got {value!r}")
    try:
        if tp is bool:
            if isinstance(value, str):
                low = value.lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if tp is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return int(value)
        if tp is float:
            return float(value)
        if tp is str:
            return str(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected {tp.__name__}, got {value!r}") from None
    return value


def from_dict(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    """Build dataclass ``cls`` from a (possibly partial) nested dict, rejecting unknown keys."""
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    known = {f.name for f in dataclasses.fields(cls)}
    for key, value in data.items():
        name = key.replace("-", "_")
        if name not in known:
            raise ConfigError(f"unknown setting {prefix}{key!r}; known: {', '.join(sorted(known))}")
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                raise ConfigError(f"{prefix}{key}: expected a table, got {value!r}")
            kwargs[name] = from_dict(tp, value, f"{prefix}{name}.")
        else:
            kwargs[name] = coerce(value, tp, prefix + name)
    return cls(**kwargs)


def merge(base: Any, overrides: dict[str, Any]) -> Any:
    """A copy of dataclass ``base`` with nested ``overrides`` applied."""
    data = to_dict(base)
    _deep_update(data, overrides)
    return from_dict(type(base), data)


def _deep_update(dst: dict[str, Any], src: dict[str, Any]) -> None:
    for k, v in src.items():
        k = k.replace("-", "_")
        if isinstance(v, dict) and isinstance(dst.get(k), dict) and k != "env_kwargs":
            _deep_update(dst[k], v)
        else:
            dst[k] = v


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict of a dataclass (tuples become lists, as TOML stores them)."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        return v

    return conv(cfg)


_SEED_MAX = 2**32 - 1  # NumPy's PCG64 takes more, but JAX keys and env seeds are 32-bit


def validate(cfg: TrainConfig) -> TrainConfig:
    """Check ranges that the types cannot express; return ``cfg`` unchanged."""
    if cfg.algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {cfg.algo!r}; choose one of {', '.join(ALGOS)}")
    nonneg = {
        "steps": cfg.steps,
        "episodes": cfg.episodes,
        "warmup_steps": cfg.warmup_steps,
        "eval_every": cfg.eval_every,
        "eval_episodes": cfg.eval_episodes,
        "checkpoint_every": cfg.checkpoint_every,
        "stop_after_evals": cfg.stop_after_evals,
        "trace_every": cfg.trace_every,
        "frozen_evals": cfg.frozen_evals,
        "seed": cfg.seed,
    }
    for name, v in nonneg.items():
        if v < 0:
            raise ConfigError(f"{name} must be >= 0, got {v}; pass a non-negative number")
    if cfg.seed > _SEED_MAX:
        raise ConfigError(f"seed must be <= {_SEED_MAX} (it seeds 32-bit RNGs), got {cfg.seed}")
    if not (cfg.checkpoint_minutes >= 0 and math.isfinite(cfg.checkpoint_minutes)):
        raise ConfigError(f"checkpoint_minutes must be >= 0 (0: off), got {cfg.checkpoint_minutes}")
    if not (cfg.stop_at_unix >= 0 and math.isfinite(cfg.stop_at_unix)):
        raise ConfigError(f"stop_at_unix must be a Unix time >= 0 (0: never), got "
                          f"{cfg.stop_at_unix}")
    if any(m < 1 for m in cfg.eval_marks):
        raise ConfigError(f"eval_marks must be steps >= 1, got {list(cfg.eval_marks)}")
    if cfg.eval_every > 0 and cfg.eval_episodes < 1:
        raise ConfigError(
            "eval_episodes must be >= 1 while evaluations are on; pass --eval-episodes N or "
            "--eval-every 0 to turn them off"
        )
    if not cfg.log_every_s >= 0:
        raise ConfigError(f"log_every_s must be >= 0 seconds, got {cfg.log_every_s}")
    if cfg.steps == 0 and cfg.episodes == 0:
        raise ConfigError("no budget: set --steps N or --episodes N (> 0)")
    if cfg.updates_per_step < 1:
        raise ConfigError(f"updates_per_step must be >= 1, got {cfg.updates_per_step}")
    for name in ALGORITHMS:
        getattr(cfg, name).check()
    sub = cfg.survival
    for f in dataclasses.fields(sub):
        v = getattr(sub, f.name)
        if f.name.endswith(("hidden",)):
            if not v or any(h <= 0 for h in v):
                raise ConfigError(f"survival.{f.name} must be positive sizes, got {v}")
        elif f.name.endswith(("batch_size", "buffer_size", "candidates")) and v <= 0:
            raise ConfigError(f"survival.{f.name} must be > 0, got {v}")
        elif f.name in ("lr", "recovery_lr") and not (v > 0 and math.isfinite(v)):
            raise ConfigError(f"survival.{f.name} must be a positive number, got {v}")
    sv = cfg.survival
    if not 0 < sv.gamma_danger < 1:
        raise ConfigError(f"survival.gamma_danger must be in (0, 1), got {sv.gamma_danger}")
    if sv.danger_policy == "gated" and (sv.avoid != "recovery" or sv.gate != "threshold"):
        raise ConfigError("survival.danger_policy = gated follows the recovery actor past the "
                          "threshold: set survival.avoid = recovery and survival.gate = threshold")
    if not 0 < sv.danger_prior < 1:
        raise ConfigError(f"survival.danger_prior must be in (0, 1), got {sv.danger_prior}")
    if not 0 < sv.danger_tau <= 1:
        raise ConfigError(f"survival.danger_tau must be in (0, 1], got {sv.danger_tau}")
    if sv.pretrain_steps < 0 or sv.pretrain_episodes < 1:
        raise ConfigError("survival.pretrain_steps must be >= 0 and survival.pretrain_episodes "
                          f">= 1, got {sv.pretrain_steps} and {sv.pretrain_episodes}")
    if sv.pretrain_steps and not sv.pretrain:
        raise ConfigError("survival.pretrain_steps needs a dataset: set survival.pretrain PATH")
    if not 0 <= sv.failure_fraction <= 1:
        raise ConfigError(f"survival.failure_fraction must be in [0, 1], got {sv.failure_fraction}")
    if not cfg.survival.threshold >= 0:
        raise ConfigError(f"survival.threshold must be >= 0, got {cfg.survival.threshold}")
    if not (cfg.survival.gate_reward_scale > 0 and math.isfinite(cfg.survival.gate_reward_scale)):
        raise ConfigError("survival.gate_reward_scale must be a positive number")
    return cfg


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML config file into a nested dict, with a one-line error on bad syntax."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {p} not found; check the path") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {p} is a directory; name a .toml file") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {p} ({e.strerror}); check it") from None
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"config file {p} is not UTF-8 text (byte {e.start}); save it as UTF-8"
        ) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {p} is not valid TOML ({e}); fix the syntax") from None


def dump_toml(cfg: TrainConfig) -> str:
    data = to_dict(cfg)

    # TOML has no null and no infinity in tomli_w; store them in ways load_toml reads back.
    def clean(d: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            if v is None:
                continue
            out[k] = clean(v) if isinstance(v, dict) else v
        return out

    return tomli_w.dumps(clean(data))
