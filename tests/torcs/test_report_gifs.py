"""``sorl report --gifs``: each variant's best evaluation driven again in a real TORCS window
from its trace, as GIFs of the decisive part of the track (side by side for a paired grid),
embedded while they still show the best evaluations.

The committed short grid on the lineage's setting (docs/results/lineage-env-small) is the data;
its best traces are cut to their first 60 steps so that the windowed replays are short.
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sorl.cli.reproduce import report_main
from sorl.experiments.report.clips import decisive_steps
from sorl.video import read_video

pytestmark = pytest.mark.torcs

REPO = Path(__file__).resolve().parents[2]
GRID = REPO / "docs" / "results" / "lineage-env-small"


def load(p: Path) -> dict[str, np.ndarray]:
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def test_the_decisive_part_is_the_tight_corner_or_where_the_drive_ended():
    best = load(GRID / "runs" / "ddpg-paper-a-s4-785c2bde" / "traces" / "eval-best.npz")
    i0, i1, what = decisive_steps(best, "road/g-track-1")
    assert "60 m left corner at 931-1026 m" in what
    dist = best["dist"]
    # the approach 80 m before the corner to 20 m after it, on the first lap
    assert 845 <= dist[i0] <= 860 and 1040 <= dist[i1 - 1] <= 1047, (dist[i0], dist[i1 - 1])
    short = load(GRID / "runs" / "so-ddpg-paper-a-gaussian-s1-aa379b5c" / "traces"
                 / "eval-best.npz")  # fmt: skip
    j0, j1, what = decisive_steps(short, "road/g-track-1")
    assert j1 == len(short["action"]) and "last 100 m" in what
    assert short["raced"][-1] - short["raced"][j0] <= 100.5


def cut_grid(tmp_path: Path, steps: int = 60, paired: bool = False) -> Path:
    out = tmp_path / "grid"
    shutil.copytree(GRID, out, ignore=shutil.ignore_patterns("figures", "report.md"))
    for p in out.glob("runs/*/traces/eval-best.npz"):
        t = load(p)
        buf = io.BytesIO()
        np.savez_compressed(buf, **{k: v[:steps] for k, v in t.items()})
        p.write_bytes(buf.getvalue())
    if paired:
        m = json.loads((out / "manifest.json").read_text())
        m["grids"]["lineage-env"]["pairing"] = "seed"
        (out / "manifest.json").write_text(json.dumps(m))
    return out


def test_report_gifs_replay_the_best_evaluations(tmp_path, render_tools, capsys):
    res = cut_grid(tmp_path)
    assert report_main([str(res), "--reps", "200", "--gifs"]) == 0, capsys.readouterr().err
    figs = res / "figures"
    meta = json.loads((figs / "lineage-env-best-evals.json").read_text())
    assert [a["variant"] for a in meta["arms"]] == ["ddpg", "so-ddpg-c"]
    for a in meta["arms"]:
        assert a["matched"] and a["max_speed_diff"] == 0.0, a  # the replay is the evaluation
        assert a["steps"] == [0, 60]
        frames = read_video(figs / f"lineage-env-best-eval-{a['variant']}.gif")
        assert len(frames) == 31 and frames[0].shape == (240, 320, 3)  # every second frame
    report = (res / "report.md").read_text()
    assert "![ddpg](figures/lineage-env-best-eval-ddpg.gif)" in report
    assert "the replay's speed equalled the evaluation's at every step" in report

    # a new best evaluation: the old GIFs are no longer embedded as if they showed it
    p = res / "runs" / meta["arms"][0]["run"] / "traces" / "eval-best.npz"
    t = load(p)
    t["speed"] = t["speed"] + 1.0
    buf = io.BytesIO()
    np.savez_compressed(buf, **t)
    p.write_bytes(buf.getvalue())
    assert report_main([str(res), "--reps", "200"]) == 0
    report = (res / "report.md").read_text()
    assert "show older best evaluations" in report and ".gif)" not in report


def test_a_paired_grid_gets_one_side_by_side_gif(tmp_path, render_tools, capsys):
    res = cut_grid(tmp_path, steps=30, paired=True)
    assert report_main([str(res), "--reps", "200", "--gifs"]) == 0, capsys.readouterr().err
    frames = read_video(res / "figures" / "lineage-env-best-evals.gif")
    assert len(frames) == 16 and frames[0].shape == (240, 640, 3)
    left, right = frames[-1][:, :320].astype(int), frames[-1][:, 320:].astype(int)
    assert left.std() > 20 and right.std() > 20, "a blank half"
    assert np.abs(left - right).max() > 100, "the two halves are the same clip"
    report = (res / "report.md").read_text()
    assert "![ddpg, so-ddpg-c](figures/lineage-env-best-evals.gif)" in report


def test_gifs_without_a_window_fail_in_one_line(tmp_path, monkeypatch, capsys):
    res = cut_grid(tmp_path, steps=5)
    monkeypatch.setenv("PATH", str(tmp_path))  # no Xvfb, no xdotool
    assert report_main([str(res), "--reps", "200", "--gifs"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "run scripts/install-render.sh" in err, err
    assert not (res / "figures" / "lineage-env-best-evals.json").exists()
