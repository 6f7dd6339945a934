"""Loading a results directory for the report: each planned run's logs, summary, speed facts
and metrics (:mod:`sorl.experiments.analysis.metrics`), grouped per grid and variant as the manifest
plans them. Only complete runs (``summary.json``) enter the statistics; failed and unfinished
runs keep their state."""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sorl import diagnostics
from sorl.experiments.analysis import metrics
from sorl.experiments.run.manifest import ResultsError, read_manifest, run_variants
from sorl.runlog import read_jsonl

#: How many identical evaluations after exploration's end make a run *frozen*
#: (:func:`sorl.diagnostics.frozen_since`) when its config does not say (``frozen_evals``: runs
#: logged before the setting).
FROZEN_K = 5


@dataclass
class Run:
    """One run directory as the report sees it."""

    run_id: str
    dir: Path
    state: str  # done | failed | incomplete | missing
    episodes: list[dict[str, Any]] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    speed: dict[str, Any] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    m: dict[str, Any] = field(default_factory=dict)
    #: What the run is: its ``grid:variant`` names in the manifest (a shared run has several)
    #: and its seed; the run id alone names only algorithm, reward, label and seed.
    names: list[str] = field(default_factory=list)
    seed: int | None = None
    #: The run's ``config.toml`` (nested, as written by the trainer); empty when absent.
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``grid:variant`` of every grid that plans the run, e.g. ``avoid:so-ddpg-a-...``."""
        return ", ".join(self.names)


def _json(p: Path) -> dict[str, Any]:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _toml(p: Path) -> dict[str, Any]:
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def load_run(results: Path, run_id: str, target: float, budget: int) -> Run:
    d = results / "runs" / run_id
    status = _json(d / "status.json")
    if (d / "summary.json").exists():
        state = "done"
    elif status.get("state") == "failed":
        state = "failed"
    elif d.exists():
        state = "incomplete"
    else:
        state = "missing"
    r = Run(run_id, d, state, read_jsonl(d / "episodes.jsonl"), read_jsonl(d / "evals.jsonl"),
            _json(d / "summary.json"), _json(d / "speed.json"), list(status.get("errors", [])),
            config=_toml(d / "config.toml"))
    r.m = metrics.run_metrics(r.episodes, r.evals, target, budget)
    # frozen: the same evaluation k times or more since exploration ended (None: not), with the
    # run's own k, as its summary.json says
    k = int(r.config.get("frozen_evals", FROZEN_K))
    r.m["frozen_episode"] = diagnostics.frozen_since(
        r.evals, k, diagnostics.exploration_end_step(r.config))
    r.m["collapsed_episode"] = diagnostics.collapsed_since(r.evals, k)
    return r


_ID_SEED = re.compile(r"-s(\d+)-[0-9a-f]+$")


def run_seed(r: Run, planned: int) -> int:
    """The run's seed, from its ``config.toml``; ``planned`` (its place in the manifest) where
    it has none yet. A config whose seed differs from the run id's is an error naming the run."""
    if "seed" not in r.config:
        return planned
    seed = int(r.config["seed"])
    m = _ID_SEED.search(r.run_id)
    if m is not None and int(m.group(1)) != seed:
        raise ResultsError(f"run {r.run_id}: its config.toml says seed {seed}, its id seed "
                           f"{m.group(1)}; restore the run's config.toml from git or delete "
                           "the run directory to train it again")
    return seed


@dataclass
class VariantData:
    name: str
    algo: str
    reward: str | None
    label: str | None
    target: float
    budget: int
    runs: list[Run]
    #: R* over the first k steps, per k (the grid's ``target_at``; empty when it has none).
    target_at: dict[int, float] = field(default_factory=dict)

    @property
    def done(self) -> list[Run]:
        return [r for r in self.runs if r.state == "done"]

    def conv(self) -> tuple[list[float], list[bool]]:
        return ([float(r.m["convergence_episode"]) for r in self.done],
                [bool(r.m["converged"]) for r in self.done])

    def final(self) -> list[float]:
        return [r.m["final_return"] for r in self.done if math.isfinite(r.m["final_return"])]


def load_results(results: Path) -> tuple[dict[str, Any], dict[str, dict[str, VariantData]]]:
    """The manifest and, per grid and variant, its runs with their metrics."""
    m = read_manifest(results)
    if m is None:
        raise ResultsError(f"{results} has no manifest.json: not a results directory written "
                           "by sorl reproduce; check the path")
    grids: dict[str, dict[str, VariantData]] = {}
    cache: dict[str, Run] = {}
    names = run_variants(m)
    for gname, g in m["grids"].items():
        grids[gname] = {}
        for vname, v in g["variants"].items():
            runs = []
            # a variant's runs are listed by seed, from the grid's first seed
            for planned, rid in enumerate(v["runs"], start=int(g.get("first_seed", 0))):
                if rid not in cache:
                    r = cache[rid] = load_run(results, rid, float(v["target"]),
                                              int(g["episodes"]))
                    r.names, r.seed = names.get(rid, []), run_seed(r, planned)
                runs.append(cache[rid])
            grids[gname][vname] = VariantData(
                vname, v["algo"], v.get("reward"), v.get("label"), float(v["target"]),
                int(g["episodes"]), runs,
                {int(k): float(x) for k, x in v.get("target_at", {}).items()})
    return m, grids
