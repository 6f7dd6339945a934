"""Checkpoints written before the agent was one class composed with a layer (2026-12-24) load and
resume: classes that moved are found where they are now, the gate totals the Progress held as
fields become the agent's totals, and the logs they wrote are kept as they were."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import sorl
from sorl import checkpoint
from sorl.cli import main
from sorl.runlog import read_jsonl
from sorl.survival.layer import SurvivalLayer

OLD = Path(__file__).parent / "data" / "runs-2026-12-23"


def _records(path: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read_jsonl(path)]


@pytest.mark.parametrize("algo", ["so-ddpg", "ddpg"])
def test_an_old_checkpoint_loads_with_its_classes_where_they_are_now(algo: str) -> None:
    payload = checkpoint.load(OLD / algo)
    assert type(payload["config"].ddpg).__module__ == "sorl.algorithms.ddpg"
    assert type(payload["agent"]["state"]).__module__ == "sorl.algorithms.ddpg"
    agent = sorl.load(OLD / algo)
    assert agent.updates == payload["agent"]["updates"] > 0
    assert isinstance(agent.layer, SurvivalLayer) == algo.startswith("so-")
    if algo == "so-ddpg":
        assert agent.layer.labelled.size > 0 and agent.layer.terminations > 0


@pytest.mark.parametrize("algo", ["so-ddpg", "ddpg"])
def test_an_old_run_resumes_keeping_its_logs_and_totals(tmp_path: Path, algo: str) -> None:
    rd = tmp_path / algo
    shutil.copytree(OLD / algo, rd)
    old_eps, old_evals = _records(rd / "episodes.jsonl"), _records(rd / "evals.jsonl")
    old_summary = json.loads((rd / "summary.json").read_text())
    rc = main(["train", "--resume", str(rd), "--episodes", "30", "--progress", "false",
               "--log-every-s", "0", "--json"])  # fmt: skip
    assert rc == 0
    eps, evals = _records(rd / "episodes.jsonl"), _records(rd / "evals.jsonl")
    assert len(eps) == 30 and eps[:20] == old_eps
    assert len(evals) == 3 and evals[:2] == old_evals
    summary = json.loads((rd / "summary.json").read_text())
    assert summary["episodes"] == 30
    if algo == "so-ddpg":
        # the 20 old episodes' firings were carried over from the old Progress fields
        fired = sum(int(e.get("gate_activations") or 0) for e in eps)
        assert summary["gate_activations"] == fired > old_summary["gate_activations"] > 0
        assert summary["gate_episodes"] == sum(int(e.get("gate_activations") or 0) > 0
                                               for e in eps)  # fmt: skip
    else:
        assert "gate_activations" not in summary
    # progress.csv: the old rows under today's columns, one row per episode
    rows = (rd / "progress.csv").read_text().splitlines()
    assert len(rows) == 31 and rows[0].startswith("episode,step,")
