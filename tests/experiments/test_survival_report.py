"""A ``kind = "survival"`` claim: grid validation, and the report's Kaplan-Meier figure and
table with the verdict by the grid file's rule (one-sided log-rank, Holm)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sorl.cli import main
from sorl.experiments.plan.grid import GridError, load_grid
from sorl.experiments.run.manifest import prepare_results, write_manifest
from tests.experiments.conftest import MINI
from tests.experiments.test_report import _write_run

FASTER = '''kind = "faster"
pairs = [["so-ddpg", "ddpg"]]'''


def _grid(tmp_path: Path, claim: str) -> Path:
    p = tmp_path / "g.toml"
    p.write_text(MINI.read_text().replace(FASTER, claim))
    return p


def test_survival_claim_fields_are_checked(tmp_path: Path) -> None:
    g = load_grid(str(_grid(tmp_path, 'kind = "survival"\npairs = [["so-ddpg", "ddpg"]]\n'
                                      'alpha = 0.01\ncorrection = "none"')), "quick")
    assert (g.claims[0].alpha, g.claims[0].correction) == (0.01, "none")
    for claim, msg in [
        ('kind = "survival"\npairs = [["so-ddpg", "ddpg"]]\nalpha = 2', "alpha must be"),
        ('kind = "survival"\npairs = [["so-ddpg", "ddpg"]]\ncorrection = "bonf"',
         "correction must be one of holm, none"),
        ('kind = "survival"', "needs pairs"),
        (FASTER + "\nalpha = 0.05", "belong to a 'survival' claim"),
    ]:
        with pytest.raises(GridError, match=msg):
            load_grid(str(_grid(tmp_path, claim)), "quick")
    # the rule's fields do not enter the plan of other claims: committed grids keep their hash
    assert "alpha" not in load_grid(str(MINI), "quick").claims[0].plan()


def test_report_survival_claim(tmp_path: Path) -> None:
    g = load_grid(str(_grid(tmp_path, 'kind = "survival"\npairs = [["so-ddpg", "ddpg"]]\n'
                                      'alpha = 0.05\ncorrection = "holm"')), "quick", seeds=5)
    res = tmp_path / "res"
    m = prepare_results(res, [g], "quick")
    res.mkdir()
    write_manifest(res, m)
    for r in g.runs():  # SO-DDPG converges at episode 2 (seed 4: never); DDPG never
        so = r.variant == "so-ddpg"
        _write_run(res / "runs" / r.run_id, 2 if so and r.seed < 4 else None, 6, so, r.seed)
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    assert "**Claim 1**" in text and "**supported** — so-ddpg vs ddpg: supported" in text
    row = next(line for line in text.splitlines() if line.startswith("| so-ddpg vs ddpg |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # n, converged by H, medians, RMST at H = 6: 4/5 runs at 2, one censored -> 2 + 4 * 1/5
    assert cells[1:5] == ["5 / 5", "4 / 0", "2 / not reached", "3 / 6"]
    assert cells[5].startswith("-3 [")
    assert float(cells[7]) == float(cells[9]) < 0.05  # one comparison: Holm p = raw p
    assert cells[-1] == "**supported**"
    assert "Holm-adjusted p" in text and "P(converges faster), description" in text
    p = res / "figures" / "mini-km-claim1.png"
    assert p.exists() and p.stat().st_size > 5000 and "figures/mini-km-claim1.png" in text
    assert not re.search(r"\bnan\b|\binf\b", text, re.IGNORECASE)


def test_interim_look_has_no_verdict(tmp_path: Path) -> None:
    """Before every planned run is complete a survival claim is inconclusive, however the runs
    so far look: a pre-registered test is read once, on the planned sample."""
    g = load_grid(str(_grid(tmp_path, 'kind = "survival"\npairs = [["so-ddpg", "ddpg"]]')),
                  "quick", seeds=5)
    res = tmp_path / "res"
    m = prepare_results(res, [g], "quick")
    res.mkdir()
    write_manifest(res, m)
    for r in g.runs():  # as above, but seed 4 of DDPG never ran
        so = r.variant == "so-ddpg"
        if so or r.seed < 4:
            _write_run(res / "runs" / r.run_id, 2 if so and r.seed < 4 else None, 6, so, r.seed)
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    assert "**inconclusive** — the grid is not complete (runs done: ddpg 4/5)" in text
    assert "**Interim look** (runs done: so-ddpg 5/5, ddpg 4/5)" in text
    row = next(line for line in text.splitlines() if line.startswith("| so-ddpg vs ddpg |"))
    assert row.rstrip().endswith("| — (interim) |") and "**supported**" not in row
