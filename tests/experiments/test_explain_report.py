"""What explains a run, in `sorl report`: the frozen column and count, the evaluation-return,
end-distance and speed-distance figures, and old runs that logged none of it."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest

from sorl.cli import main
from sorl.envs.torcs.tracks import corners, data_dir
from sorl.experiments.plan.grid import load_grid
from sorl.experiments.report.figures import unwrap_start
from sorl.experiments.run.manifest import prepare_results, write_manifest
from tests.experiments.conftest import MINI

#: g-track-1's length (m), as the track loader computes it.
LENGTH = 2057.56
STEPS = 40  # per training episode
DECAY = 100  # exploration noise ends at this step
HAS_TRACK = (data_dir() / "tracks" / "road" / "g-track-1" / "g-track-1.xml").exists()


def _config(algo: str, seed: int) -> str:
    return (f'algo = "{algo}"\nseed = {seed}\n\n[env_kwargs]\ntrack = "road/g-track-1"\n\n'
            f"[ddpg]\nnoise_decay_steps = {DECAY}\n")


def _trace(n: int, top: float) -> dict[str, np.ndarray]:
    """A best evaluation: starts 100 m before the line, crashes at 980 m."""
    raced = np.linspace(0.0, 1080.0, n)
    dist = np.where(raced < 100.0, LENGTH - 100.0 + raced, raced - 100.0)
    z = np.zeros(n)
    return {"dist": dist, "raced": raced, "speed": np.linspace(0.0, top, n), "steer": z,
            "throttle": z + 1.0, "brake": z, "gear": z + 3, "damage": z, "track_pos": z,
            "danger": z, "fired": z, "reward": z + 1.0, "x": raced, "y": z}


def _write_run(d: Path, algo: str, seed: int, *, frozen_from: int | None = None,
               new: bool = True, n: int = 20) -> None:
    """``n`` episodes, an evaluation every 2; ``frozen_from``: the episode from which every
    evaluation repeats one trajectory; ``new=False``: records as runs logged them before the
    saturation, distance and digest fields (no trace of the best evaluation either)."""
    d.mkdir(parents=True)
    (d / "config.toml").write_text(_config(algo, seed))
    rng = np.random.default_rng(seed)
    eps, evals = [], []
    for i in range(n):
        e = {"episode": i, "step": STEPS * (i + 1), "return": float(10 + i + rng.random()),
             "length": STEPS, "terminated": True, "truncated": False, "gate_activations": 0}
        if new:
            raced = float(rng.uniform(50, 1000))
            e |= {"saturated": [0.1, 0.5, 0.0], "end_distance": raced,
                  "end_from_start": raced - 100 if raced > 100 else LENGTH - 100 + raced}
        eps.append(e)
        if (i + 1) % 2 == 0:
            ep = i + 1
            same = frozen_from is not None and ep >= frozen_from
            ev = {"eval": len(evals), "episode": ep, "step": STEPS * ep,
                  "eval_return": 25.0 if same else float(20 + ep + rng.random()),
                  "eval_length": 33.0, "eval_survived": 0.0}
            if new:
                ev |= {"eval_digest": "f00d" if same else f"{seed}-{ep}", "eval_distance": 900.0,
                       "eval_saturated": [1.0, 1.0, 1.0] if same else [0.2, 0.3, 0.0]}
            evals.append(ev)
    (d / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    (d / "evals.jsonl").write_text("".join(json.dumps(e) + "\n" for e in evals))
    summary = {"episodes": n, "updates": 100 * n, "wall_s": 2.0 * n, "stop_reason": "budget"}
    if new:
        summary |= {"frozen": frozen_from is not None, "frozen_episode": frozen_from}
    (d / "summary.json").write_text(json.dumps(summary))
    if new:
        (d / "traces").mkdir()
        np.savez(d / "traces" / "eval-best.npz", **_trace(300, 150.0 + 20 * seed))


def _results(tmp_path: Path) -> tuple[Path, dict[str, list]]:
    g = load_grid(str(MINI), "quick", seeds=3)
    res = tmp_path / "res"
    m = prepare_results(res, [g], "quick")
    m["invocations"].append({"command": "sorl reproduce mini", "started": "2026-01-01T00:00:00",
                             "commit": "abc", "machine": {"nproc": 2, "cpu": "test CPU"},
                             "workers": 2, "backend": "local", "matmul_flops": 5e10,
                             "finished": True, "wall_s": 12.0, "runs_done": 6})
    res.mkdir()
    write_manifest(res, m)
    runs: dict[str, list] = {"ddpg": [], "so-ddpg": []}
    for r in g.runs():
        runs[r.variant].append(r)
    return res, runs


def _row(text: str, run_id: str) -> str:
    return next(ln for ln in text.splitlines() if ln.startswith(f"| `{run_id}` |"))


def test_report_marks_the_frozen_run_and_draws_what_explains_runs(tmp_path: Path) -> None:
    res, runs = _results(tmp_path)
    ddpg, so = runs["ddpg"], runs["so-ddpg"]
    # ddpg seed 0 repeats one evaluation from episode 8 (step 320, after exploration's end at
    # step 100): 7 identical evaluations; seed 1 never repeats; seed 2 is an old-style run
    _write_run(res / "runs" / ddpg[0].run_id, "ddpg", 0, frozen_from=8)
    _write_run(res / "runs" / ddpg[1].run_id, "ddpg", 1)
    _write_run(res / "runs" / ddpg[2].run_id, "ddpg", 2, new=False)
    # so-ddpg seed 0 repeats 4 times only (from episode 14): not frozen at k = 5
    _write_run(res / "runs" / so[0].run_id, "so-ddpg", 0, frozen_from=14)
    for r in so[1:]:
        _write_run(res / "runs" / r.run_id, "so-ddpg", r.seed)
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    assert "| run id | grid:variant | seed | state | episodes | frozen |" in text
    # its evaluations are saturated too: collapsed, with exploration over as well
    assert _row(text, ddpg[0].run_id).endswith(
        "| 20 | frozen since episode 8; collapsed since episode 8 |")
    for r in [*ddpg[1:], *so]:
        assert _row(text, r.run_id).endswith("| 20 | — |"), r.run_id
    assert text.count("frozen since episode") == 1
    # the secondary table counts frozen runs per arm
    assert re.search(r"^\| ddpg \|.*\| 1/3 \|$", text, re.M)
    assert re.search(r"^\| so-ddpg \|.*\| 0/3 \|$", text, re.M)
    for f in ("mini-eval-returns.png", "mini-episodes.png", "mini-end-distance.png",
              "mini-speed-distance.png"):
        p = res / "figures" / f
        assert p.exists() and p.stat().st_size > 5000 and f"figures/{f}" in text
    if HAS_TRACK:
        assert "left r 60 m at 931-1026 m" in text
    else:
        assert "corners not shaded" in text
    assert not re.search(r"\bnan\b|\binf\b", text, re.IGNORECASE)


def test_old_runs_report_without_the_new_figures(tmp_path: Path) -> None:
    """Runs logged before the new fields (no digest, distances, trace of the best evaluation,
    nor config.toml): no crash, no end-distance or speed figure, nothing frozen."""
    res, runs = _results(tmp_path)
    for r in [*runs["ddpg"], *runs["so-ddpg"]]:
        _write_run(res / "runs" / r.run_id, r.variant, r.seed, new=False)
        (res / "runs" / r.run_id / "config.toml").unlink()
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    assert "frozen since" not in text
    assert (res / "figures" / "mini-eval-returns.png").exists()
    for f in ("mini-end-distance.png", "mini-speed-distance.png"):
        assert not (res / "figures" / f).exists() and f not in text


def test_old_records_freeze_by_return_and_length(tmp_path: Path) -> None:
    """A run logged before the digest, whose evaluations repeat one return and length after
    exploration ended, is frozen too (its config names the noise's end)."""
    res, runs = _results(tmp_path)
    for r in [*runs["ddpg"], *runs["so-ddpg"]]:
        _write_run(res / "runs" / r.run_id, r.variant, r.seed, new=False,
                   frozen_from=6 if r.seed == 1 else None)
    assert main(["report", str(res), "--reps", "200"]) == 0
    text = (res / "report.md").read_text()
    assert text.count("frozen since episode 6") == 2  # ddpg and so-ddpg seed 1


def test_unwrap_start() -> None:
    t = _trace(120, 100.0)
    x = unwrap_start(t["dist"], LENGTH)
    np.testing.assert_allclose(x, t["raced"] - 100.0, atol=1e-9)
    # without the track's length it is read off the crossing
    np.testing.assert_allclose(unwrap_start(t["dist"], None, t["raced"]), x, atol=1e-6)
    # a car that started after the line, and a later lap, keep TORCS's coordinate
    d = np.array([5.0, 500.0, 2000.0, 3.0])
    np.testing.assert_array_equal(unwrap_start(d, LENGTH), d)
    assert unwrap_start(np.array([]), LENGTH).size == 0


@pytest.mark.skipif(not HAS_TRACK, reason="TORCS track data (Debian torcs-data) not installed")
def test_corners_of_g_track_1() -> None:
    cs = corners("road/g-track-1")
    assert cs and all(r <= 150.0 and side in ("left", "right") for _a, _b, r, side in cs)
    assert all(a < b <= c for (a, b, *_), (c, *_r) in itertools.pairwise(cs))
    # the "local optimum" corner: a 60 m left-hander after the long 200 m right-hander
    hit = [c for c in cs if c[0] < 980.0 < c[1]]
    assert len(hit) == 1
    a, b, r, side = hit[0]
    assert side == "left" and r == pytest.approx(60.0) and 925 < a < 935 and 1020 < b < 1030
    assert not any(c[0] < 800.0 < c[1] for c in cs)  # the 200 m right-hander is not a corner
    assert len(corners("road/g-track-1", max_radius=1e9)) > len(cs)


def test_rolling_mean() -> None:
    from sorl.experiments.report.figures import _rolling

    x = np.asarray([1.0, 0.0, 1.0, 1.0, 0.0])
    assert _rolling(x, 2).tolist() == [1.0, 0.5, 0.5, 1.0, 0.5]
    assert _rolling(x, 10).tolist() == pytest.approx([1.0, 0.5, 2 / 3, 0.75, 0.6])
