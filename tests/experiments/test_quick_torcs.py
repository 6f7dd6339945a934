"""The quick preset end to end on the real TORCS: every run of fig5 and fig6 trains, the report
and its figures are written, and the numbers in it are present and finite."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sorl.experiments.analysis.loading import load_results

CMD = [sys.executable, "-c", "import sys; from sorl.cli import main; sys.exit(main())"]


@pytest.mark.torcs
def test_quick_preset_on_real_torcs(tmp_path: Path) -> None:
    res = tmp_path / "results"
    workers = str(min(2, os.cpu_count() or 1))
    out = subprocess.run([*CMD, "reproduce", "all", "--preset", "quick", "--results", str(res),
                          "--workers", workers, "--no-progress"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    m, grids = load_results(res)
    assert set(m["grids"]) == {"fig5", "fig6"}
    runs = {r.run_id: r for g in grids.values() for v in g.values() for r in v.runs}
    assert len(runs) == 12  # 16 grid runs, 4 shared between fig5 and fig6
    for r in runs.values():
        assert r.state == "done", r.run_id
        assert r.m["episodes"] == 5
        for k in ("final_return", "max_return", "survival_rate", "crashes_per_1000"):
            assert math.isfinite(r.m[k]), (r.run_id, k)
        assert all(e.get("termination") or e["truncated"] for e in r.episodes)
        speed = json.loads((r.dir / "speed.json").read_text())
        assert speed["flops_per_update"] > 0
    text = (res / "report.md").read_text()
    for claim in (1, 2, 3):
        assert re.search(rf"\*\*Claim {claim}\*\* .*: \*\*(supported|not supported|"
                         r"inconclusive)\*\*", text)
    assert not re.search(r"\bnan\b|\binf\b", text, re.IGNORECASE)
    for f in ("fig5-curves", "fig5-convergence", "fig6-curves", "fig6-convergence",
              "track-map"):
        p = res / "figures" / f"{f}.png"
        assert p.exists() and p.stat().st_size > 10_000, f
    assert "outline unavailable" not in text  # TORCS's own track data drew the map
