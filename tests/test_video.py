"""sorl.video without a simulator: the overlay's pixels, MP4/GIF round trips, atomic files,
and the command line's checks of --video / --clip."""

from __future__ import annotations

import numpy as np
import pytest

from sorl import video
from sorl.cli import main as sorl_main
from sorl.cli.torcs import main as torcs_main


def scene(i: int, h: int = 120, w: int = 160) -> np.ndarray:
    """A frame that differs with ``i``: a bright gradient with a moving bar."""
    f = np.empty((h, w, 3), np.uint8)
    f[..., 0] = np.linspace(120, 250, w, dtype=np.uint8)[None, :]
    f[..., 1] = 200
    f[..., 2] = np.linspace(250, 120, h, dtype=np.uint8)[:, None]
    f[:, (i * 7) % w : (i * 7) % w + 10] = (20, 40, 200)
    return f


def test_overlay_draws_a_panel_with_text_and_marks_avoidance():
    raw = np.full((240, 320, 3), 200, np.uint8)
    info = video.FrameInfo(12, speed_kmh=123.4, distance_m=56.7, ret=890.0,
                           action=(0.3, 0.8, 0.0), danger=0.42)  # fmt: skip
    out = video.overlay(raw, info)
    assert out.shape == raw.shape and out.dtype == np.uint8
    assert np.array_equal(raw, np.full_like(raw, 200)), "the input frame was modified"
    panel = out[:60, :100].astype(int)
    assert panel.mean() < 120, "no dark panel at the top left"
    assert (panel.min(axis=2) > 230).sum() > 30, "no white text on the panel"
    assert np.array_equal(out[-20:, -100:], raw[-20:, -100:]), "the overlay covers the scene"
    assert not (out == video.AVOID_RGB).all(axis=2).any(), "AVOID drawn on a frame without it"
    fired = video.overlay(raw, video.FrameInfo(12, fired=True))
    border = (fired == video.AVOID_RGB).all(axis=2)
    assert border[:, 0].all() and border[-1, :].all() and border[:, -1].all()
    assert border.sum() > 6 * (240 + 320), "the avoidance frame is missing"


def test_overlay_bars_follow_the_values():
    raw = np.full((240, 320, 3), 128, np.uint8)
    lo = video.overlay(raw, video.FrameInfo(1, action=(0.0, 0.0, 0.0), danger=0.0))
    hi = video.overlay(raw, video.FrameInfo(1, action=(0.0, 1.0, 0.0), danger=1.0))
    green = (hi[..., 1] > 180) & (hi[..., 0] < 100)
    assert green.sum() > 100 and ((lo[..., 1] > 180) & (lo[..., 0] < 100)).sum() == 0


@pytest.mark.parametrize("ext", [".mp4", ".gif"])
def test_a_video_decodes_back_to_its_frames(tmp_path, ext):
    path = tmp_path / f"clip{ext}"
    with video.VideoWriter(path, fps=50) as w:
        for i in range(30):
            w.add(scene(i))
    frames = video.read_video(path)
    # a GIF keeps every second frame (25 fps)
    assert len(frames) == (30 if ext == ".mp4" else 15)
    assert frames[0].shape == (120, 160, 3)
    assert np.abs(frames[0].astype(int) - frames[3].astype(int)).mean() > 3.0
    # lossy, but the picture is the one written
    err = np.abs(frames[0].astype(int) - scene(0).astype(int)).mean()
    assert err < 12.0, err
    assert not list(tmp_path.glob(".*partial*")), "a partial file was left behind"


def test_a_failed_recording_leaves_no_file(tmp_path):
    path = tmp_path / "broken.mp4"
    with pytest.raises(ValueError, match="differs"), video.VideoWriter(path) as w:
        w.add(scene(0))
        w.add(scene(1, h=60))
    assert not path.exists() and not list(tmp_path.iterdir())


def test_bad_video_paths_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        video.check_video_path(tmp_path / "x.avi")
    (tmp_path / "d.mp4").mkdir()
    with pytest.raises(ValueError, match="directory"):
        video.check_video_path(tmp_path / "d.mp4")


class _FakeEnv:
    metadata = {"render_fps": 50}  # noqa: RUF012

    def __init__(self) -> None:
        self.n = 0

    def render(self) -> np.ndarray:
        self.n += 1
        return scene(self.n)


def test_the_recorder_clips_by_distance_and_counts_avoidance(tmp_path):
    env = _FakeEnv()
    rec = video.recorder_for(env, [tmp_path / "a.mp4"], clip=(10.0, 20.0))
    rec.reset(0, np.zeros(3), {"sensors": {"distRaced": 0.0, "speedX": 0.0}})
    for k in range(30):
        info = {"sensors": {"distRaced": float(k), "speedX": 50.0}}
        rec.step(np.zeros(3), np.array([0.1, 0.5, 0.0]), 1.0, info, {"fired": k == 15})
    out = rec.close()
    assert out == [{"path": str(tmp_path / "a.mp4"), "frames": 11, "fps": 50.0, "avoid": 1}]
    assert len(video.read_video(tmp_path / "a.mp4")) == 11


def test_video_flags_are_checked_before_anything_runs(capsys, tmp_path):
    assert sorl_main(["evaluate", str(tmp_path), "--video", "x.avi"]) == 2
    assert ".mp4 or .gif" in capsys.readouterr().err
    assert sorl_main(["evaluate", str(tmp_path), "--video", "x.mp4", "--clip", "30:10"]) == 2
    assert "FROM:TO" in capsys.readouterr().err
    assert sorl_main(["evaluate", str(tmp_path), "--clip", "10:30"]) == 2
    assert "--clip needs --video" in capsys.readouterr().err
    assert torcs_main(["drive", "--video", "x.webm"]) == 2
    assert ".mp4 or .gif" in capsys.readouterr().err
    assert torcs_main(["drive", "--clip", "1:2"]) == 2
    assert "--clip needs --video" in capsys.readouterr().err
