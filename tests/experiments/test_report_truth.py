"""What the report says about its own provenance: the protocol's commits, invocations that
ended without a record, and which runs' final return was scored at the stop rule."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from sorl.experiments.analysis.loading import Run, VariantData
from sorl.experiments.report.build import _finished, protocol_lines
from sorl.experiments.report.tables import final_return_note
from sorl.experiments.run.manifest import NO_END_RECORD, close_unended

ROOT = Path(__file__).resolve().parents[2]


def test_an_invocation_without_an_end_record_gets_one_at_the_next() -> None:
    m = {"invocations": [{"started": "a", "wall_s": 10.0, "finished": True},
                         {"started": "b"},  # killed: no wall_s
                         {"started": "c", "wall_s": 5.0, "finished": False}]}
    close_unended(m)
    assert [i.get("ended") for i in m["invocations"]] == [None, NO_END_RECORD, None]
    close_unended(m)  # idempotent
    assert m["invocations"][1]["ended"] == NO_END_RECORD
    assert _finished(m["invocations"][1], last=False) == f"no ({NO_END_RECORD})"
    assert _finished({"started": "d"}, last=True).startswith("no end record")
    assert _finished(m["invocations"][2], last=False) == "no (interrupted)"
    assert _finished(m["invocations"][0], last=True) == "yes"


def test_the_protocol_commits_are_cited() -> None:
    shallow = subprocess.run(["git", "rev-parse", "--is-shallow-repository"], cwd=ROOT,
                             capture_output=True, text=True).stdout.strip()
    if shallow != "false":
        pytest.skip("needs the repository's history (a full clone)")
    lines = protocol_lines(ROOT / "docs" / "results" / "mechanism")
    # the mechanism protocol's first commit, as `git log --reverse -- PROTOCOL.md` gives it
    assert lines and "`4a9b9e8` 2026-12-16" in lines[0]
    assert protocol_lines(ROOT / "docs" / "results" / "small") == []  # no protocol there


def _run(seed: int, n: int, stop: str) -> Run:
    return Run(f"r{seed}", Path("/nowhere"), "done", episodes=[{"episode": i} for i in range(n)],
               summary={"stop_reason": stop}, seed=seed)


def test_the_final_return_note_names_the_runs_stopped_by_the_rule() -> None:
    v = VariantData("ddpg", "ddpg", "paper-a", None, 1.0, 600,
                    [_run(0, 400, "converged"), _run(1, 600, "budget")])
    (note,) = final_return_note({"ddpg": v})
    assert "ddpg 1/2: seeds 0 (400)" in note
    none = VariantData("so", "so-ddpg", "paper-a", None, 1.0, 600, [_run(2, 600, "budget")])
    assert final_return_note({"so": none}) == []
