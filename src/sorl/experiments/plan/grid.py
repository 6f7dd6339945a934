"""Experiment grids as data: ``experiments/<name>.toml`` → the list of runs to train.

A grid file names the environment, the variants (algorithm + settings, and the reward they are
trained on), the seeds, the budget, the evaluation schedule, the pre-registered targets R* and
presets (``[preset.quick]``, ``[preset.paper]``) that override any of these. What grids share
lives in a recipe file that a grid ``include``s (``experiments/recipes/``), its own keys merged
over the recipe's. Every field is checked strictly: an unknown field or a bad value is a
:class:`GridError` naming the field. See ``docs/reproduce.md`` for the format.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sorl.errors import ConfigError
from sorl.experiments.plan.recipes import deep_merge, read_toml, with_includes
from sorl.experiments.plan.schema import (
    CLAIM_KEYS,
    CLAIM_KINDS,
    CORRECTIONS,
    OWNED,
    PAIRED_ENDPOINTS,
    PAIRINGS,
    PRESET_KEYS,
    RULED,
    TOP,
    VARIANT_KEYS,
    GridError,
    check_keys,
    check_type,
)

#: Where the named grids live: the source tree's ``experiments/`` (an editable install).
GRIDS_DIR = Path(__file__).resolve().parents[4] / "experiments"


def _grids_dir() -> Path:
    """``./experiments`` when it holds grid files (a checkout), else the source tree's."""
    here = Path.cwd() / "experiments"
    return here if any(here.glob("*.toml")) else GRIDS_DIR


def grid_names() -> list[str]:
    """The named grids: the grid files of ``experiments/`` (recipes, in ``recipes/``, are not)."""
    return sorted(p.stem for p in _grids_dir().glob("*.toml"))


def grids_in_all() -> list[str]:
    """What ``sorl reproduce all`` runs: the named grids whose file says ``in_all = true`` (the
    paper's figures), in name order."""
    out = []
    for n in grid_names():
        try:
            raw = tomllib.loads((_grids_dir() / f"{n}.toml").read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
            continue  # load_grid names the problem when the grid itself is asked for
        if raw.get("in_all") is True:
            out.append(n)
    return out


def grid_titles() -> dict[str, str]:
    """Each named grid's title (its file's ``title``), for ``sorl reproduce --help``."""
    out = {}
    for n in grid_names():
        try:
            raw = tomllib.loads((_grids_dir() / f"{n}.toml").read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
            raw = {}
        out[n] = str(raw.get("title", n))
    return out

# Bookkeeping settings added after results were committed: left out of the run ids and the plan
# hash, so those results stay valid (a new setting would otherwise change every hash).
_ADDED_BOOKKEEPING = (
    "log_every_s", "checkpoint_minutes", "stop_at_unix", "frozen_evals", "eval_marks",
)  # fmt: skip
_ADDED_SETTINGS = (
    ("ddpg", "critic", "concat"),
    ("ddpg", "store_unclipped", False),
    ("survival", "gate_reward", "raw"),
    ("survival", "gate_reward_scale", 300.0),
)


#: The protocol's unseen tracks (docs/results/confirm/PROTOCOL.md): road tracks none of the
#: grids trains on; a TORCS grid's default ``generalise``.
TRACKS = ("road/alpine-1", "road/e-track-2", "road/e-track-3", "road/spring", "road/wheel-2")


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
class Claim:
    """A claim of the paper and the comparison that tests it."""

    id: int
    text: str
    kind: str  # "faster": every (so, base) pair; "insensitive": variants vs each other
    pairs: tuple[tuple[str, str], ...] = ()
    variants: tuple[str, ...] = ()
    baseline: str = ""
    # "survival" and "paired": the verdict rule, fixed in the grid file (docs/metrics.md)
    alpha: float = 0.05
    correction: str = "holm"
    # "paired": what each (arm, baseline) pair is tested on, and the distance an evaluation
    # must race for the "escape" endpoint (m)
    endpoints: tuple[str, ...] = ()
    escape_m: float | None = None

    def plan(self) -> dict[str, Any]:
        """What the plan hash sees: the rule fields only where they mean something, so that
        grids written before them keep their hash."""
        d = dataclasses.asdict(self)
        if self.kind not in RULED:
            d.pop("alpha")
            d.pop("correction")
        if self.kind != "paired":
            d.pop("endpoints")
            d.pop("escape_m")
        return d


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
                {k: c for k, c in _run_config(self, v, self.first_seed).items()
                 if k not in _ADDED_BOOKKEEPING}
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
def _without_added(cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` less the algorithm settings added later whose value computes what runs computed
    before them, so that committed runs keep their ids; any other value is a new computation."""
    out = dict(cfg)
    for section, key, old in _ADDED_SETTINGS:
        if isinstance(out.get(section), dict) and out[section].get(key, old) == old:
            out[section] = {k: v for k, v in out[section].items() if k != key}
    return out


def _identity(cfg: dict[str, Any]) -> dict[str, Any]:
    """The settings that change what a run computes: bookkeeping and unused sections dropped."""
    base = cfg["algo"].removeprefix("so-")
    out = {
        k: v
        for k, v in cfg.items()
        if k not in ("run_dir", "progress", "tensorboard", *_ADDED_BOOKKEEPING)
    }
    for section in ("ddpg", "td3", "sac"):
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
def grid_path(name: str) -> Path:
    """``fig5`` → ``experiments/fig5.toml``; a path to a ``.toml`` file is taken as is."""
    if name.endswith(".toml") or "/" in name:
        p = Path(name)
        if not p.exists():
            raise GridError(f"grid file {p} not found; check the path")
        return p
    d = _grids_dir()
    p = d / f"{name}.toml"
    if not p.exists():
        known = sorted(q.stem for q in d.glob("*.toml"))
        raise GridError(f"unknown grid {name!r}; choose one of {', '.join(known)}, all, or a "
                        "path to a grid .toml file")
    return p


def load_grid(name: str, preset: str = "paper", seeds: int | None = None) -> Grid:
    """Read and validate grid ``name`` (or a path) with ``preset`` applied; ``seeds`` overrides.

    Raises :class:`GridError` with the file and the field on any problem.
    """
    path = grid_path(name)
    raw_bytes = path.read_bytes()
    raw = read_toml(path, raw_bytes, "grid file")
    where = path.name
    check_keys(where, raw, set(TOP))
    for k, v in raw.items():
        check_type(where, k, v, TOP[k])
    raw, includes = with_includes(path, raw, (path,))
    presets = raw.get("preset", {})
    for pname, pdata in presets.items():
        check_type(where, f"preset.{pname}", pdata, dict)
        check_keys(f"{where}: [preset.{pname}]", pdata, PRESET_KEYS)
        for k, v in pdata.items():
            check_type(f"{where}: [preset.{pname}]", k, v, TOP[k])
    if preset not in presets:
        raise GridError(f"{where}: unknown preset {preset!r}; this grid has "
                        f"{', '.join(presets) or 'none'}")
    data = deep_merge({k: v for k, v in raw.items() if k != "preset"}, presets[preset])
    for req in ("name", "env", "variant", "target"):
        if req not in data:
            raise GridError(f"{where}: missing field {req!r}")
    ints = {
        "seeds": (data.get("seeds", 5), 1),
        "first_seed": (data.get("first_seed", 0), 0),
        "episodes": (data.get("episodes", 0), 1),
        "eval_every": (data.get("eval_every", 10), 1),
        "eval_episodes": (data.get("eval_episodes", 1), 1),
        "confirm_evals": (data.get("confirm_evals", 3), 0),
        "trace_every": (data.get("trace_every", 0), 0),
        "checkpoint_every": (data.get("checkpoint_every", 10), 1),
    }
    for k, (v, lo) in ints.items():
        if v < lo:
            raise GridError(f"{where} (preset {preset}): {k} must be >= {lo}, got {v}")
    if seeds is not None:
        if seeds < 1:
            raise GridError(f"--seeds must be >= 1, got {seeds}")
        ints["seeds"] = (seeds, 1)
    settings = data.get("settings", {})
    owned = sorted(set(settings) & OWNED)
    if owned:
        raise GridError(f"{where}: settings.{owned[0]} is set by the grid itself; use the "
                        "top-level field (or remove it)")
    target = data["target"]
    if not isinstance(target, dict):
        target = {"default": target}
    for k, v in target.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise GridError(f"{where}: target.{k} must be a finite number, got {v!r}")
    variants = [_variant(where, i, v) for i, v in enumerate(data["variant"])]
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
    claims = [_claim(where, i, c, set(names)) for i, c in enumerate(data.get("claim", []))]
    pairing = data.get("pairing")
    if pairing is not None and pairing not in PAIRINGS:
        raise GridError(f"{where}: pairing must be one of {', '.join(PAIRINGS)}, got "
                        f"{pairing!r}")
    for c in claims:
        if c.kind == "paired" and pairing != "seed":
            raise GridError(f"{where}: claim {c.id} is 'paired' but the grid pairs no runs; add "
                            "pairing = \"seed\" at the top of the file (arms of one seed share "
                            "their random streams)")
    target_at = _targets_at(where, data, target)
    code = str(data.get("code", ""))
    if code and not re.fullmatch(r"[0-9a-f]{7,40}", code):
        raise GridError(f"{where} (preset {preset}): code must be a git commit (7-40 hex "
                        f"digits) or \"\" for any, got {code!r}")
    g = Grid(
        generalise=_generalise_tracks(where, data),
        name=str(data["name"]),
        title=str(data.get("title", data["name"])),
        path=path,
        preset=preset,
        env=str(data["env"]),
        env_kwargs=dict(data.get("env_kwargs", {})),
        seeds=ints["seeds"][0],
        episodes=ints["episodes"][0],
        eval_every=ints["eval_every"][0],
        eval_episodes=ints["eval_episodes"][0],
        confirm_evals=ints["confirm_evals"][0],
        trace_every=ints["trace_every"][0],
        checkpoint_every=ints["checkpoint_every"][0],
        target={k: float(v) for k, v in target.items()},
        settings=settings,
        variants=variants,
        claims=claims,
        file_sha256=hashlib.sha256(raw_bytes).hexdigest(),
        includes=includes,
        first_seed=ints["first_seed"][0],
        pairing=pairing,
        code=code,
        target_at=target_at,
    )
    g.runs()  # builds every config: a bad setting fails here, naming the variant
    return g


def _targets_at(where: str, data: dict[str, Any], target: dict[str, Any]
                ) -> dict[str, dict[int, float]]:
    """``target_at``, checked: per reward of ``target``, R* at steps the evaluations record
    (``settings.eval_marks``)."""
    marks = set(data.get("settings", {}).get("eval_marks", []))
    out: dict[str, dict[int, float]] = {}
    for reward, at in data.get("target_at", {}).items():
        if reward not in target:
            raise GridError(f"{where}: target_at.{reward}: target has no {reward!r} entry")
        if not isinstance(at, dict):
            raise GridError(f"{where}: target_at.{reward} must be a table of step = R*, got "
                            f"{at!r}")
        out[reward] = {}
        for k, v in at.items():
            if not str(k).isdigit() or int(k) not in marks:
                raise GridError(f"{where}: target_at.{reward}.{k}: evaluations record no return "
                                f"at step {k}; add it to settings.eval_marks")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise GridError(f"{where}: target_at.{reward}.{k} must be a finite number, got "
                                f"{v!r}")
            out[reward][int(k)] = float(v)
    return out


def _generalise_tracks(where: str, data: dict[str, Any]) -> tuple[str, ...]:
    """The grid's ``generalise`` tracks: by default, on TORCS, the protocol's five road tracks
    (docs/results/confirm/PROTOCOL.md); ``generalise = []`` turns it off."""
    tracks = data.get("generalise")
    if tracks is None:
        return TRACKS if "Torcs" in str(data.get("env", "")) else ()
    if not all(isinstance(t, str) for t in tracks):
        raise GridError(f"{where}: generalise must be a list of track names such as "
                        "\"road/spring\"")
    return tuple(tracks)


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


def _claim(where: str, i: int, c: Any, names: set[str]) -> Claim:
    w = f"{where}: claim[{i}]"
    if not isinstance(c, dict):
        raise GridError(f"{w} must be a table ([[claim]])")
    check_keys(w, c, CLAIM_KEYS)
    for req in ("id", "text", "kind"):
        if req not in c:
            raise GridError(f"{w}: missing field {req!r}")
    if c["kind"] not in CLAIM_KINDS:
        raise GridError(f"{w}: kind must be one of {', '.join(CLAIM_KINDS)}, got {c['kind']!r}")
    pairs = tuple(tuple(p) for p in c.get("pairs", []))
    variants = tuple(c.get("variants", []))
    baseline = str(c.get("baseline", ""))
    used = [x for p in pairs for x in p] + list(variants) + ([baseline] if baseline else [])
    for p in pairs:
        if len(p) != 2:
            raise GridError(f"{w}: pairs must be [improved, baseline] pairs, got {list(p)}")
    for n in used:
        if n not in names:
            raise GridError(f"{w}: unknown variant {n!r}")
    if c["kind"] == "faster" and not pairs:
        raise GridError(f"{w}: a 'faster' claim needs pairs = [[improved, baseline], ...]")
    if c["kind"] == "insensitive" and (len(variants) < 2 or not baseline):
        raise GridError(f"{w}: an 'insensitive' claim needs variants (>= 2) and a baseline")
    if c["kind"] in RULED and not pairs:
        raise GridError(f"{w}: a {c['kind']!r} claim needs pairs = [[arm, baseline], ...]")
    if c["kind"] not in RULED and ("alpha" in c or "correction" in c):
        raise GridError(f"{w}: alpha and correction belong to a 'survival' claim or a "
                        "'paired' one; remove them")
    endpoints, escape_m = _paired_fields(w, c)
    alpha = c.get("alpha", 0.05)
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0 < alpha < 1:
        raise GridError(f"{w}: alpha must be a number between 0 and 1, got {alpha!r}")
    correction = c.get("correction", "holm")
    if correction not in CORRECTIONS:
        raise GridError(f"{w}: correction must be one of {', '.join(CORRECTIONS)}, got "
                        f"{correction!r}")
    return Claim(int(c["id"]), str(c["text"]), str(c["kind"]), pairs, variants, baseline,  # type: ignore[arg-type]
                 float(alpha), str(correction), endpoints, escape_m)


def _paired_fields(w: str, c: dict[str, Any]) -> tuple[tuple[str, ...], float | None]:
    """A claim's ``endpoints`` and ``escape_m``: given for a ``paired`` claim only, the
    endpoints a non-empty list from :data:`PAIRED_ENDPOINTS`, ``escape_m`` (m) a positive
    number exactly when "escape" is one of them."""
    if c["kind"] != "paired":
        if "endpoints" in c or "escape_m" in c:
            raise GridError(f"{w}: endpoints and escape_m belong to a 'paired' claim; remove "
                            "them")
        return (), None
    eps = c.get("endpoints")
    if (not isinstance(eps, list) or not eps or any(e not in PAIRED_ENDPOINTS for e in eps)
            or len(set(eps)) != len(eps)):
        raise GridError(f"{w}: a 'paired' claim needs endpoints, a list of distinct names from "
                        f"{', '.join(PAIRED_ENDPOINTS)}, got {eps!r}")
    esc = c.get("escape_m")
    if "escape" in eps:
        if (isinstance(esc, bool) or not isinstance(esc, (int, float)) or not math.isfinite(esc)
                or esc <= 0):
            raise GridError(f"{w}: the 'escape' endpoint needs escape_m, the distance (m) an "
                            f"evaluation must race, a number > 0; got {esc!r}")
        return tuple(eps), float(esc)
    if esc is not None:
        raise GridError(f"{w}: escape_m belongs to the 'escape' endpoint; add it to endpoints "
                        "or remove escape_m")
    return tuple(eps), None


def load_grids(which: str, preset: str, seeds: int | None = None) -> list[Grid]:
    """A named grid (``fig5``), ``all`` (:func:`grids_in_all`) or a path → the grids to run."""
    names = grids_in_all() if which == "all" else [which]
    return [load_grid(n, preset, seeds) for n in names]
