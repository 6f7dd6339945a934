"""Experiment grids as data: ``experiments/<name>.toml`` → the list of runs to train.

A grid file names the environment, the variants (algorithm + settings, and the reward they are
trained on), the seeds, the budget, the evaluation schedule, the pre-registered targets R* and
presets (``[preset.quick]``, ``[preset.paper]``) that override any of these. What grids share
lives in a recipe file that a grid ``include``s (``experiments/recipes/``), its own keys merged
over the recipe's. Every field is checked strictly: an unknown field or a bad value is a
:class:`GridError` naming the field. See ``docs/reproduce.md`` for the format.

Here: the runs a grid plans and their identity (run ids, the plan hash), and the loading that
puts a grid together; the named grids are :mod:`.catalogue`'s, the claims :mod:`.claims`' and
the checks of the top-level fields :mod:`.fields`'.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sorl.algorithms import ALGORITHMS
from sorl.errors import ConfigError
from sorl.experiments.plan.catalogue import (
    GRIDS_DIR,
    grid_names,
    grid_path,
    grid_titles,
    grids_in_all,
)
from sorl.experiments.plan.claims import Claim, grid_pairing, parse_claim
from sorl.experiments.plan.fields import (
    TRACKS,
    apply_preset,
    code_pin,
    generalise_tracks,
    grid_counts,
    grid_settings,
    grid_targets,
    targets_at,
)
from sorl.experiments.plan.recipes import deep_merge, read_toml, with_includes
from sorl.experiments.plan.schema import (
    OWNED,
    TOP,
    VARIANT_KEYS,
    GridError,
    check_keys,
    check_type,
)

# The grid's public names, those of the modules split out of this one (catalogue, claims,
# fields) included: they are imported from here.
__all__ = [
    "GRIDS_DIR",
    "TRACKS",
    "Claim",
    "Grid",
    "GridError",
    "RunSpec",
    "Variant",
    "grid_names",
    "grid_path",
    "grid_titles",
    "grids_in_all",
    "load_grid",
    "load_grids",
    "run_id",
]

# Bookkeeping settings added after results were committed: left out of the run ids and the plan
# hash, so those results stay valid (a new setting would otherwise change every hash).
_ADDED_BOOKKEEPING = (
    "log_every_s", "checkpoint_minutes", "stop_at_unix", "frozen_evals", "eval_marks",
)  # fmt: skip
#: Settings added after every committed grid's plan hash (the TD danger critic and the recovery
#: actor, 2026-12-24; off by default): left out of the plan hash and the run ids at their
#: defaults.
_ADDED_SINCE_PLANS = tuple(("survival", k, v) for k, v in (
    ("danger", "labels"), ("gamma_danger", 0.99), ("danger_tau", 0.005),
    ("danger_policy", "task"), ("danger_prior", 0.5), ("not_failures", []),
    ("failure_fraction", 0.0), ("recovery_hidden", [64, 64]), ("recovery_lr", 1e-3),
    ("pretrain", ""), ("pretrain_steps", 0), ("pretrain_policy", "random"),
    ("pretrain_episodes", 50),
))  # fmt: skip
_ADDED_SETTINGS = (
    ("ddpg", "critic", "concat"),
    ("ddpg", "store_unclipped", False),
    ("survival", "gate_reward", "raw"),
    ("survival", "gate_reward_scale", 300.0),
    *_ADDED_SINCE_PLANS,
)


@dataclass(frozen=True)
class Variant:
    """One arm of a grid: an algorithm with its settings, trained on one reward."""

    name: str
    algo: str
    reward: str | None
    settings: dict[str, Any]

    @property
    def label(self) -> str | None:
        """The NA label shape (survival variants only)."""
        if not self.algo.startswith("so-"):
            return None
        sv = self.settings.get("survival", {})
        return str(self.settings.get("label", sv.get("label", "gaussian")))


@dataclass(frozen=True)
class RunSpec:
    """One training run of a grid: its identity, where it lives, and its full config."""

    run_id: str
    grid: str
    variant: str
    seed: int
    config: dict[str, Any]  # nested TrainConfig settings, run_dir excluded


@dataclass
class Grid:
    """A grid file with one preset applied."""

    name: str
    title: str
    path: Path
    preset: str
    env: str
    env_kwargs: dict[str, Any]
    seeds: int
    episodes: int
    eval_every: int
    eval_episodes: int
    confirm_evals: int
    trace_every: int
    checkpoint_every: int
    target: dict[str, float]
    settings: dict[str, Any]
    variants: list[Variant]
    claims: list[Claim] = field(default_factory=list)
    file_sha256: str = ""
    #: The recipe files the grid file includes (directly or through another), with their sha256.
    includes: list[tuple[Path, str]] = field(default_factory=list)
    #: Tracks each run that converges is evaluated on (sorl.experiments.generalise); not part of
    #: what a run computes, so not of its id or the plan.
    generalise: tuple[str, ...] = ()
    #: The first seed: runs use seeds first_seed .. first_seed + seeds - 1.
    first_seed: int = 0
    #: How arms are paired for ``paired`` claims: "seed" (the runs of one seed), or None.
    pairing: str | None = None
    #: R* over the first k steps per reward and k (``target_at``; k among ``eval_marks``): the
    #: secondary endpoints of a shorter max-allowed step. Enters the plan hash only when set.
    target_at: dict[str, dict[int, float]] = field(default_factory=dict)
    #: The sorl commit the grid must train on (``code``, a pre-registered grid's protocol fixes
    #: it; empty: any). Bookkeeping: not part of a run id or the plan hash.
    code: str = ""

    def seed_list(self) -> list[int]:
        """The seeds of every variant, in order."""
        return list(range(self.first_seed, self.first_seed + self.seeds))

    def target_for(self, v: Variant) -> float:
        """R* of variant ``v`` (by its reward; ``default`` when the env has no reward option)."""
        return self.target[v.reward if v.reward is not None else "default"]

    def target_at_for(self, v: Variant) -> dict[int, float]:
        """R* of variant ``v`` over the first k steps, per k of ``target_at`` (may be empty)."""
        return self.target_at.get(v.reward if v.reward is not None else "default", {})

    def max_steps(self) -> int | None:
        ms = self.env_kwargs.get("max_episode_steps")
        return int(ms) if ms is not None else None

    def runs(self) -> list[RunSpec]:
        """Every (variant, seed) run, in a stable order (variant, then seed)."""
        return [self._run(v, s) for v in self.variants for s in self.seed_list()]

    def _run(self, v: Variant, seed: int) -> RunSpec:
        cfg = _run_config(self, v, seed)
        return RunSpec(run_id(cfg), self.name, v.name, seed, cfg)

    def plan_hash(self) -> str:
        """Hash of what the grid means (the configs of the first seed of every variant, the
        claims and the pairing): comments and layout of the file do not change it; another
        preset, setting or first seed does. The pairing enters only when there is one, so that
        grids written before it keep their hash."""
        data: dict[str, Any] = {
            "runs": [
                _without(_ADDED_SINCE_PLANS,
                         {k: c for k, c in _run_config(self, v, self.first_seed).items()
                          if k not in _ADDED_BOOKKEEPING})
                for v in self.variants
            ],
            "variants": [v.name for v in self.variants],
            "claims": [c.plan() for c in self.claims],
        }
        if self.pairing is not None:
            data["pairing"] = self.pairing
        if self.target_at:
            data["target_at"] = {r: {str(k): v for k, v in sorted(t.items())}
                                 for r, t in sorted(self.target_at.items())}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


# -- identity --------------------------------------------------------------------------------
def _without(added: tuple[tuple[str, str, Any], ...], cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` less the ``added`` (section, key, default) settings that hold their default."""
    out = dict(cfg)
    for section, key, old in added:
        if isinstance(out.get(section), dict) and out[section].get(key, old) == old:
            out[section] = {k: v for k, v in out[section].items() if k != key}
    return out


def _without_added(cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` less the algorithm settings added later whose value computes what runs computed
    before them, so that committed runs keep their ids; any other value is a new computation."""
    return _without(_ADDED_SETTINGS, cfg)


def _identity(cfg: dict[str, Any]) -> dict[str, Any]:
    """The settings that change what a run computes: bookkeeping and unused sections dropped."""
    base = cfg["algo"].removeprefix("so-")
    out = {
        k: v
        for k, v in cfg.items()
        if k not in ("run_dir", "progress", "tensorboard", *_ADDED_BOOKKEEPING)
    }
    for section in ALGORITHMS:
        if section != base:
            out.pop(section, None)
    out = _without_added(out)
    if not cfg["algo"].startswith("so-"):
        out.pop("survival", None)
    else:
        # SO runs before 2026-12-12 drew D's minibatches from the base agent's generator; since
        # then the survival layer has streams of its own (common random numbers), so the same
        # settings compute another run: a marker keeps the two apart.
        out["survival_streams"] = "own"
    return out


def run_id(cfg: dict[str, Any]) -> str:
    """Readable, content-addressed run name: ``so-ddpg-paper-a-gaussian-s0-1a2b3c4d``.

    Two grids that ask for the same run (fig5's and fig6's DDPG on reward A) get the same id,
    so it is trained once and shared.
    """
    h = hashlib.sha256(json.dumps(_identity(cfg), sort_keys=True).encode()).hexdigest()[:8]
    parts = [cfg["algo"]]
    reward = cfg.get("env_kwargs", {}).get("reward")
    if reward is not None:
        parts.append(str(reward))
    if cfg["algo"].startswith("so-"):
        parts.append(str(cfg["survival"]["label"]))
    parts.append(f"s{cfg['seed']}")
    parts.append(h)
    return "-".join(parts)


def _run_config(g: Grid, v: Variant, seed: int) -> dict[str, Any]:
    from sorl.api import nest_settings
    from sorl.config import TrainConfig, merge, to_dict, validate

    env_kwargs = dict(g.env_kwargs)
    if v.reward is not None:
        env_kwargs["reward"] = v.reward
    top = {
        "seed": seed,
        "env": g.env,
        "env_kwargs": env_kwargs,
        "episodes": g.episodes,
        "steps": 0,
        "eval_every": g.eval_every,
        "eval_episodes": g.eval_episodes,
        "stop_after_evals": g.confirm_evals,
        "stop_return": g.target_for(v),
        "trace_every": g.trace_every,
        "checkpoint_every": g.checkpoint_every,
        "progress": False,
        "tensorboard": False,
        # the grid's own view reports the runs; a status line per worker would interleave with it
        "log_every_s": 0.0,
    }
    where = f"{g.path.name}: variant {v.name!r}"
    try:
        cfg = merge(TrainConfig(algo=v.algo), nest_settings(v.algo, g.settings))  # type: ignore[arg-type]
        cfg = merge(cfg, nest_settings(v.algo, v.settings))
        cfg = validate(merge(cfg, top))
    except ConfigError as e:
        raise GridError(f"{where}: {e}") from None
    d = to_dict(cfg)
    d.pop("run_dir", None)
    if not math.isfinite(d["stop_return"]):
        raise GridError(f"{where}: target R* must be a finite number")
    return d


# -- loading ---------------------------------------------------------------------------------
def load_grid(name: str, preset: str = "paper", seeds: int | None = None) -> Grid:
    """Read and validate grid ``name`` (or a path) with ``preset`` applied; ``seeds`` overrides.

    Raises :class:`GridError` with the file and the field on any problem.
    """
    path = grid_path(name)
    raw_bytes = path.read_bytes()
    where = path.name
    raw, includes = _read_grid_file(path, raw_bytes)
    data = apply_preset(where, raw, preset)
    # each step raises on its field; this order decides which of several problems in one
    # file is the one reported
    counts = grid_counts(where, preset, data, seeds)
    settings = grid_settings(where, data)
    target = grid_targets(where, data)
    variants = _grid_variants(where, data, target, path, includes)
    names = {v.name for v in variants}
    claims = [parse_claim(where, i, c, names) for i, c in enumerate(data.get("claim", []))]
    pairing = grid_pairing(where, data, claims)
    target_at = targets_at(where, data, target)
    code = code_pin(where, preset, data)
    g = Grid(
        generalise=generalise_tracks(where, data),
        name=str(data["name"]),
        title=str(data.get("title", data["name"])),
        path=path,
        preset=preset,
        env=str(data["env"]),
        env_kwargs=dict(data.get("env_kwargs", {})),
        seeds=counts["seeds"],
        episodes=counts["episodes"],
        eval_every=counts["eval_every"],
        eval_episodes=counts["eval_episodes"],
        confirm_evals=counts["confirm_evals"],
        trace_every=counts["trace_every"],
        checkpoint_every=counts["checkpoint_every"],
        target={k: float(v) for k, v in target.items()},
        settings=settings,
        variants=variants,
        claims=claims,
        file_sha256=hashlib.sha256(raw_bytes).hexdigest(),
        includes=includes,
        first_seed=counts["first_seed"],
        pairing=pairing,
        code=code,
        target_at=target_at,
    )
    g.runs()  # builds every config: a bad setting fails here, naming the variant
    return g


def _read_grid_file(path: Path, raw_bytes: bytes
                    ) -> tuple[dict[str, Any], list[tuple[Path, str]]]:
    """The grid file's fields (``raw_bytes``, read from ``path``), each checked against the
    schema, with the recipes it includes merged beneath them; and those recipes."""
    raw = read_toml(path, raw_bytes, "grid file")
    where = path.name
    check_keys(where, raw, set(TOP))
    for k, v in raw.items():
        check_type(where, k, v, TOP[k])
    return with_includes(path, raw, (path,))


def _grid_variants(where: str, data: dict[str, Any], target: dict[str, Any], path: Path,
                   includes: list[tuple[Path, str]]) -> list[Variant]:  # fmt: skip
    """The grid's ``[[variant]]``s: at least one, their names distinct, each trained on a
    reward that ``target`` has an R* for. The recipes variants include join ``includes``."""
    variants, own = [], set(includes)
    for i, v in enumerate(data["variant"]):
        if isinstance(v, dict) and "include" in v:
            v = _variant_recipe(where, i, v, path, own, includes)
        variants.append(_variant(where, i, v))
    if not variants:
        raise GridError(f"{where}: no [[variant]]")
    names = [v.name for v in variants]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise GridError(f"{where}: variant name {sorted(dup)[0]!r} is used twice")
    for v in variants:
        key = v.reward if v.reward is not None else "default"
        if key not in target:
            raise GridError(f"{where}: variant {v.name!r} trains on {key!r} but target has no "
                            f"{key!r} entry (R* per reward)")
    return variants


def _variant_recipe(where: str, i: int, v: dict[str, Any], path: Path,
                    grids: set[tuple[Path, str]],
                    includes: list[tuple[Path, str]]) -> dict[str, Any]:  # fmt: skip
    """Variant ``v`` with the ``settings`` of the recipe it ``include``s merged beneath its own:
    those of every recipe on the way that the grid does not include itself (``grids``). Those
    recipes may not set the environment (a variant changes the learner) and join
    ``includes``."""
    w = f"{where}: variant[{i}]"
    inc = v["include"]
    check_type(w, "include", inc, str)
    _, chain = with_includes(path, {"include": inc}, (path,))
    settings: dict[str, Any] = {}
    # the recipes on the way that the grid does not include itself, deepest first: the grid's
    # own (and its preset's) settings stay beneath the variant's only where the variant's
    # recipes set nothing
    for f in reversed([f for f in chain if f not in grids]):
        raw = read_toml(f[0], f[0].read_bytes(), "recipe file")
        if "env" in raw or "env_kwargs" in raw:
            raise GridError(f"{w}: include {inc!r}: {f[0].name} sets the environment; a "
                            "variant's recipe may change the learner only (include it at the "
                            "grid's top)")
        settings = deep_merge(settings, dict(raw.get("settings", {})))
        if f not in includes:
            includes.append(f)
    own = {k: x for k, x in v.items() if k != "include"}
    own["settings"] = deep_merge(settings, dict(v.get("settings", {})))
    return own


def _variant(where: str, i: int, v: Any) -> Variant:
    w = f"{where}: variant[{i}]"
    if not isinstance(v, dict):
        raise GridError(f"{w} must be a table ([[variant]])")
    check_keys(w, v, VARIANT_KEYS)
    for req in ("name", "algo"):
        if req not in v:
            raise GridError(f"{w}: missing field {req!r}")
        check_type(w, req, v[req], str)
    from sorl.config import ALGOS

    if v["algo"] not in ALGOS:
        raise GridError(f"{w}: algo: unknown algorithm {v['algo']!r}; choose one of "
                        f"{', '.join(ALGOS)}")
    settings = dict(v.get("settings", {}))
    check_type(w, "settings", settings, dict)
    owned = sorted(set(settings) & OWNED)
    if owned:
        raise GridError(f"{w}: settings.{owned[0]} is set by the grid itself")
    if "label" in v:
        check_type(w, "label", v["label"], str)
        settings.setdefault("survival", {})["label"] = v["label"]
    reward = v.get("reward")
    if reward is not None:
        check_type(w, "reward", reward, str)
    return Variant(str(v["name"]), str(v["algo"]), reward, settings)


def load_grids(which: str, preset: str, seeds: int | None = None) -> list[Grid]:
    """A named grid (``fig5``), ``all`` (:func:`grids_in_all`) or a path → the grids to run."""
    names = grids_in_all() if which == "all" else [which]
    return [load_grid(n, preset, seeds) for n in names]
