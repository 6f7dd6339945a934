"""`sorl report` on a hand-made results directory: tables, verdicts, figures, failed runs."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np

from sorl.cli import main
from sorl.experiments.plan.grid import load_grid
from sorl.experiments.run.manifest import prepare_results, write_manifest
from tests.experiments.conftest import MINI


def _write_run(d: Path, conv_at: int | None, n: int, so: bool, seed: int) -> None:
    d.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    eps, evals = [], []
    for i in range(n):
        ok = conv_at is not None and i + 1 >= conv_at
        eps.append({"episode": i, "step": 40 * (i + 1), "return": float(10 + 5 * i + rng.random()),
                    "length": 40, "terminated": not ok, "truncated": ok,
                    "gate_activations": 3 if so else 0})
        if (i + 1) % 2 == 0:
            evals.append({"eval": len(evals), "episode": i + 1, "step": 40 * (i + 1),
                          "eval_return": 40.0 if ok else 20.0, "eval_survived": float(ok)})
    (d / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    (d / "evals.jsonl").write_text("".join(json.dumps(e) + "\n" for e in evals))
    (d / "summary.json").write_text(json.dumps({"episodes": n, "updates": 100 * n,
                                                "wall_s": 2.0 * n, "stop_reason": "budget"}))
    (d / "speed.json").write_text(json.dumps({"updates": 100 * n, "wall_s": 2.0 * n,
                                              "flops_per_update": 1.5e5}))
    if so:
        t = np.linspace(0, 2 * np.pi, 50)
        buf = io.BytesIO()
        np.savez(buf, reward=np.ones(50), danger=np.linspace(0, 1, 50),
                 fired=(np.arange(50) % 7 == 0).astype(float), x=100 * np.cos(t),
                 y=100 * np.sin(t), dist=np.arange(50.0))
        (d / "traces").mkdir()
        for ep in (0, n - 1):
            (d / "traces" / f"episode-{ep:06d}.npz").write_bytes(buf.getvalue())


def test_report_from_hand_made_runs(tmp_path: Path) -> None:
    g = load_grid(str(MINI), "quick", seeds=3)
    res = tmp_path / "res"
    m = prepare_results(res, [g], "quick")
    m["invocations"].append({"command": "sorl reproduce mini", "started": "2026-01-01T00:00:00",
                             "commit": "abc", "machine": {"nproc": 2, "cpu": "test CPU"},
                             "workers": 2, "backend": "local", "matmul_flops": 5e10,
                             "finished": True, "wall_s": 12.0, "runs_done": 5,
                             "runs_failed": ["x"]})
    res.mkdir()
    write_manifest(res, m)
    runs = {r.run_id: r for r in g.runs()}
    so = [r for r in runs.values() if r.variant == "so-ddpg"]
    base = [r for r in runs.values() if r.variant == "ddpg"]
    for r in so:  # SO-DDPG converges at episode 2 every time
        _write_run(res / "runs" / r.run_id, 2, 6, True, r.seed)
    for r in base[:2]:  # DDPG never does; its third run failed twice
        _write_run(res / "runs" / r.run_id, None, 6, False, r.seed)
    failed = res / "runs" / base[2].run_id
    failed.mkdir(parents=True)
    (failed / "status.json").write_text(json.dumps(
        {"state": "failed", "attempts": 2, "errors": ["EnvError: boom", "EnvError: boom"]}))
    (res / "FINDINGS.md").write_text("SO-DDPG converged in every run.\n")
    assert main(["report", str(res), "--reps", "500"]) == 0
    text = (res / "report.md").read_text()
    assert "**Claim 1**" in text and "**supported**" in text
    # the person's reading sits under the claims, before the grid's tables
    assert (text.index("## Claims") < text.index("## What it shows and does not\n\n"
                                                 "SO-DDPG converged in every run.\n")
            < text.index("| variant |"))
    assert "test CPU" in text and "`sorl reproduce mini`" in text
    # a failed run and every run directory are named with their variant and seed
    assert f"`{base[2].run_id}` (mini:ddpg, seed 2): failed: EnvError: boom" in text
    assert f"| `{base[2].run_id}` | mini:ddpg | 2 | failed | 0 | — |" in text
    assert f"| `{so[0].run_id}` | mini:so-ddpg | 0 | done | 6 | — |" in text
    assert re.search(r"\| so-ddpg \| 3/3 \| 3/3 \| 2 \[2, 2\]", text)
    assert re.search(r"\| ddpg \| 2/3 \(1 failed\) \| 0/2 \| ≥ 6 \[6, 6\] \(2 censored", text)
    assert not re.search(r"\bnan\b|\binf\b", text, re.IGNORECASE)
    for f in ("mini-curves.png", "mini-convergence.png", "track-map.png"):
        p = res / "figures" / f
        assert p.exists() and p.stat().st_size > 5000 and f"figures/{f}" in text


def test_report_numbers_never_read_minus_zero() -> None:
    from sorl.experiments.report.safety_tables import _f

    assert _f(-0.2, 0) == "0" and _f(-0.001) == "0.00"  # a lead of -0.2 m rounds to 0
    assert _f(-0.6, 0) == "-1" and _f(2.345, 1) == "2.3" and _f(None) == "—"
    assert _f(float("nan")) == "—"
