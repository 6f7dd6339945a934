"""``sorl torcs drive --render DIR``: a real TORCS window under Xvfb, screenshots, cleanup.

The rendered tests need Xvfb, xdotool and Mesa's software GL (the ``render_tools`` fixture of
conftest.py installs them or skips).
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from test_torcs_real import torcs_pids

from sorl.cli.torcs import main
from sorl.envs.torcs import render


def our_processes() -> set[int]:
    """Live (non-zombie) Xvfb/torcs-bin processes whose parent is this test process."""
    return torcs_pids(names=("Xvfb", "torcs-bin"))


def test_bad_render_options_are_usage_errors(capsys):
    assert main(["drive", "--render", "/tmp/x", "--camera", "11/0"]) == 2
    assert main(["drive", "--render", "/tmp/x", "--render-size", "640"]) == 2
    assert "WxH" in capsys.readouterr().err
    assert render.parse_camera("behind") == (1, 0)
    assert render.parse_camera("0/2") == (0, 2)


@pytest.mark.torcs
def test_missing_tools_name_the_install_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path))  # no Xvfb, no xdotool
    rc = main(["drive", "--max-steps", "5", "--render", str(tmp_path / "shots")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Xvfb" in err and "xdotool" in err and "run scripts/install-render.sh" in err
    assert not our_processes()


@pytest.mark.torcs
def test_prepare_local_writes_a_windowed_quick_race(tmp_path):
    from sorl.envs.torcs.launcher import find_install
    from sorl.envs.torcs.tracks import resolve_track

    local = render.prepare_local(
        find_install(), resolve_track("e-track-2"), tmp_path, size=(800, 600), camera="top",
        damage=True, start_m=100.0,
    )
    race = (local / "config/raceman/quickrace.xml").read_text()
    assert 'val="e-track-2"' in race and 'val="sorlbridge"' in race
    # the race's settings are the headless race's (the lineage's start and damage here)
    assert '<attnum name="distance to start" val="100"/>' in race
    assert '<attnum name="damage factor" val="1.0"/>' in race
    assert 'val="normal"' in race and "results only" not in race
    screen = (local / "config/screen.xml").read_text()
    assert '<attnum name="x" val="800"/>' in screen and '<attnum name="y" val="600"/>' in screen
    assert '<attnum name="camera head list" val="3"/>' in (local / "config/graph.xml").read_text()
    assert 'val="openal"' not in (local / "config/sound.xml").read_text()
    assert (local / "drivers/sorlbridge/sorlbridge.xml").is_file()


@pytest.mark.torcs
def test_rendered_drive_saves_screenshots_and_leaves_no_process(tmp_path, render_tools, capsys):
    out = tmp_path / "shots"
    rc = main(["drive", "--max-steps", "200", "--render", str(out), "--render-every", "50"])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "steps        200 / 200" in text.out, text.out
    assert "screenshots  5 in" in text.out, text.out
    shots = sorted(out.glob("step_*.png"))
    assert [p.name for p in shots] == [f"step_{i:05d}.png" for i in (0, 50, 100, 150, 200)]
    frames = [np.asarray(Image.open(p).convert("RGB"), dtype=np.float32) for p in shots]
    for p, f in zip(shots, frames, strict=True):
        assert f.shape == (480, 640, 3), p
        assert f.std() > 20.0, f"{p} looks blank (pixel std {f.std():.1f})"
        assert len(np.unique(f.reshape(-1, 3)[::7], axis=0)) > 200, f"{p}: too few colours"
    assert np.abs(frames[0] - frames[-1]).mean() > 3.0, "the scene did not change while driving"
    assert not our_processes(), "Xvfb/torcs-bin left running"
    assert not render.live_pids()


@pytest.mark.torcs
def test_a_failed_start_kills_xvfb_and_torcs(render_tools):
    from sorl.envs.torcs.tracks import resolve_track

    w = render.WindowedTorcs(resolve_track("g-track-1"), menu_timeout=0.3)
    with pytest.raises(render.RenderError, match="timed out"):
        w.start()
    assert w.x is not None and w.alive() and w.x.proc.poll() is None
    w.close()
    w.close()  # idempotent
    assert not our_processes() and not render.live_pids()
    assert not w.workdir.exists()
