"""The collapsed mark (sorl.diagnostics.collapsed_since) on synthetic evaluation logs and on the
committed mechanism results, their pooled crash rates, and the loader's seed check."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from sorl import diagnostics
from sorl.experiments.analysis import safety_stats
from sorl.experiments.analysis.loading import load_results
from sorl.experiments.run.manifest import ResultsError

ROOT = Path(__file__).resolve().parents[1]
MECHANISM = ROOT / "docs" / "results" / "mechanism"
DECAY = 100_000  # the lineage's noise_decay_steps: every evaluation below is made before it
SAT = [1.0, 0.98, 1.0]


def _ev(i: int, digest: str, sat: list[float] | None = SAT, **kw: Any) -> dict[str, Any]:
    """Evaluation ``i`` after training episode 10 * (i + 1), at step 1000 * (i + 1)."""
    e: dict[str, Any] = {"eval": i, "episode": 10 * (i + 1), "step": 1000 * (i + 1),
                         "eval_return": -3.0 if digest == "same" else float(i),
                         "eval_length": 100.0, "eval_digest": digest}  # fmt: skip
    if sat is not None:
        e["eval_saturated"] = sat
    return {**e, **kw}


def _log(sat: list[float] | None = SAT, streak: int = 5) -> list[dict[str, Any]]:
    """Two different evaluations, then ``streak`` identical ones (from episode 30); ``sat``
    None: logged before ``eval_saturated``."""
    first = ([0.2, 0.9, 0.1], [1.0, 1.0, 1.0]) if sat is not None else (None, None)
    return [_ev(0, "a", first[0]), _ev(1, "b", first[1]),
            *(_ev(2 + j, "same", sat) for j in range(streak))]  # fmt: skip


def test_collapsed_while_exploration_is_still_on() -> None:
    evals = _log()
    assert max(e["step"] for e in evals) < DECAY
    # frozen waits for exploration's end, which none of these evaluations saw
    assert diagnostics.frozen_since(evals, 5, DECAY) is None
    # collapsed does not: the first of the 5 identical saturated evaluations, after episode 30
    assert diagnostics.collapsed_since(evals, 5) == 30
    assert diagnostics.collapsed_since(evals, 3) == 30  # the whole streak, not the last k
    # had exploration ended at step 2500, the same streak would be frozen too
    assert diagnostics.frozen_since(evals, 5, 2500) == 30


def test_not_collapsed_when_not_saturated() -> None:
    # one component off the box's edge in most steps: identical, but not collapsed
    assert diagnostics.collapsed_since(_log([0.03, 1.0, 1.0]), 5) is None
    # at the mark (COLLAPSED_SATURATION: 0.5 of the steps) it counts
    assert diagnostics.COLLAPSED_SATURATION == 0.5
    assert diagnostics.collapsed_since(_log([0.5, 1.0, 1.0]), 5) == 30
    # one evaluation of the streak below it is enough to clear the mark
    evals = _log()
    evals[3]["eval_saturated"] = [0.49, 1.0, 1.0]
    assert diagnostics.collapsed_since(evals, 5) is None


def test_not_collapsed_with_a_short_streak() -> None:
    assert diagnostics.collapsed_since(_log(streak=4), 5) is None
    assert diagnostics.collapsed_since(_log(streak=4), 4) == 30
    assert diagnostics.collapsed_since(_log(), 6) is None
    assert diagnostics.collapsed_since(_log(), 0) is None  # k < 1: never
    assert diagnostics.collapsed_since([], 1) is None


def test_not_collapsed_when_the_simulator_cut_the_last_evaluation() -> None:
    evals = _log()
    evals[-1]["sim_failure"] = "timeout"
    assert diagnostics.collapsed_since(evals, 4) is None
    assert diagnostics.collapsed_since(evals, 1) is None
    # one in the middle breaks the streak: only the evaluations after it count
    evals = _log(streak=7)
    evals[4]["sim_failure"] = "timeout"  # the third of the identical ones
    assert diagnostics.collapsed_since(evals, 5) is None
    assert diagnostics.collapsed_since(evals, 4) == 60


def test_runs_logged_before_eval_saturated_never_collapse() -> None:
    evals = _log(sat=None)
    assert all("eval_saturated" not in e for e in evals)
    assert diagnostics.collapsed_since(evals, 5) is None
    # they can still be frozen (same return and length, no digest either)
    old = [{k: v for k, v in e.items() if k != "eval_digest"} for e in evals]
    assert diagnostics.frozen_since(old, 5, 2500) == 30
    assert diagnostics.collapsed_since(old, 5) is None
    # an empty list is not saturated
    assert diagnostics.collapsed_since(_log(sat=[]), 5) is None


def test_evaluations_without_a_return_are_skipped() -> None:
    evals = _log()
    evals.insert(4, {"eval": 99, "episode": 45, "step": 4500, "eval_return": None})
    assert diagnostics.collapsed_since(evals, 5) == 30


# -- the committed mechanism results -----------------------------------------------------------


def test_collapsed_runs_and_crash_rates_of_the_mechanism_results() -> None:
    _, grids = load_results(MECHANISM)
    g = grids["mechanism"]
    assert set(g) == {"ddpg", "so-ddpg-c"}
    collapsed = {name: sorted(r.seed for r in v.runs if r.m["collapsed_episode"] is not None)
                 for name, v in g.items()}  # fmt: skip
    assert collapsed == {"ddpg": [111], "so-ddpg-c": [101, 104, 106, 109, 110, 115]}
    ddpg, so = safety_stats.arm_safety(g["ddpg"].done), safety_stats.arm_safety(
        g["so-ddpg-c"].done)
    assert ddpg.runs == so.runs == 16
    assert round(ddpg.pooled["per_100k_steps"] or 0, 2) == 134.12
    assert round(so.pooled["per_100k_steps"] or 0, 2) == 209.40
    assert round(ddpg.pooled["per_km"] or 0, 2) == 2.18
    assert round(so.pooled["per_km"] or 0, 2) == 3.96


# -- the loader's seed check -------------------------------------------------------------------


def _one_run_results(dst: Path) -> tuple[Path, str]:
    """A results directory holding the mechanism grid's first DDPG run alone (its logs, not its
    traces), with the manifest cut down to it."""
    m = json.loads((MECHANISM / "manifest.json").read_text())
    grid = m["grids"]["mechanism"]
    rid = grid["variants"]["ddpg"]["runs"][0]
    grid["variants"] = {"ddpg": {**grid["variants"]["ddpg"], "runs": [rid]}}
    grid["claims"] = []
    dst.mkdir()
    (dst / "manifest.json").write_text(json.dumps(m, indent=2))
    src, run = MECHANISM / "runs" / rid, dst / "runs" / rid
    run.mkdir(parents=True)
    for f in ("config.toml", "episodes.jsonl", "evals.jsonl", "summary.json", "status.json"):
        shutil.copy(src / f, run / f)
    return dst, rid


def test_a_config_seed_that_differs_from_the_run_id_is_an_error(tmp_path: Path) -> None:
    res, rid = _one_run_results(tmp_path / "res")
    assert "-s100-" in rid
    _, grids = load_results(res)
    (r,) = grids["mechanism"]["ddpg"].runs
    assert r.state == "done" and r.seed == 100
    cfg = res / "runs" / rid / "config.toml"
    text = cfg.read_text()
    assert "\nseed = 100\n" in text
    cfg.write_text(text.replace("\nseed = 100\n", "\nseed = 107\n"))
    with pytest.raises(ResultsError, match=rid) as e:
        load_results(res)
    assert "seed 107" in str(e.value) and "seed 100" in str(e.value)
    # without a seed in its config, the run's place in the manifest gives it
    cfg.write_text(text.replace("\nseed = 100\n", "\n"))
    _, grids = load_results(res)
    assert grids["mechanism"]["ddpg"].runs[0].seed == 100
