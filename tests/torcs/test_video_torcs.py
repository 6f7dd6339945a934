"""Videos of real TORCS episodes: ``render_mode="rgb_array"`` (a TORCS window under Xvfb),
Gymnasium's ``RecordVideo`` on it, ``sorl torcs drive --video`` and ``sorl evaluate --video``.

Windowed races run at TORCS's real-time pace (~50 steps/s), so the episodes here are short.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from test_render import our_processes

from sorl import video
from sorl.cli import main as sorl_main
from sorl.cli.torcs import main as torcs_main
from sorl.envs.torcs import ENV_ID, register
from sorl.envs.torcs.controllers import pcontroller
from sorl.envs.torcs.env import LINEAGE, TorcsLaneKeepingEnv

pytestmark = pytest.mark.torcs


def has_panel(frame: np.ndarray) -> bool:
    """The overlay's dark panel with white text at the top left."""
    panel = frame[:50, :90].astype(int)
    return panel.mean() < 110 and (panel.min(axis=2) > 200).sum() > 20


def red_border(frame: np.ndarray) -> bool:
    """The AVOID frame: the left and right columns red (after lossy coding)."""
    edge = np.concatenate([frame[60:-10, 1], frame[60:-10, -2]]).astype(int)
    return bool(np.mean((edge[:, 0] > 170) & (edge[:, 1] < 90) & (edge[:, 2] < 90)) > 0.9)


def drive(env: TorcsLaneKeepingEnv, steps: int) -> np.ndarray:
    obs, _ = env.reset()
    seen = [obs]
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(pcontroller(obs))
        seen.append(obs)
        if term or trunc:
            break
    return np.stack(seen)


def test_a_rendered_episode_is_the_headless_episode_on_the_lineage_setting(render_tools):
    # the lineage's setting: the env shifts (gears by speed), the 100 m start, damage on
    headless = TorcsLaneKeepingEnv(max_episode_steps=None, **LINEAGE)
    windowed = TorcsLaneKeepingEnv(max_episode_steps=None, render_mode="rgb_array",
                                   render_size=(320, 240), **LINEAGE)  # fmt: skip
    try:
        a = drive(headless, 150)
        b = drive(windowed, 150)
        frame = windowed.render()
    finally:
        headless.close()
        windowed.close()
    assert a.shape == b.shape == (151, 29)
    assert np.array_equal(a, b), "the window's race is not the headless race"
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 20
    assert not our_processes()


def test_record_video_works_unchanged_on_the_env(tmp_path, render_tools):
    register()
    env = gym.make(ENV_ID, render_mode="rgb_array", max_episode_steps=40,
                   render_size=(320, 240))  # fmt: skip
    assert env.metadata["render_fps"] == 50
    env = gym.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda e: True,
                                   name_prefix="torcs")  # fmt: skip
    try:
        obs, _ = env.reset()
        for _ in range(40):
            obs, _, term, trunc, _ = env.step(pcontroller(obs))
            if term or trunc:
                break
    finally:
        env.close()
    files = sorted(tmp_path.glob("torcs-episode-0.mp4"))
    assert files, list(tmp_path.iterdir())
    frames = video.read_video(files[0])
    assert len(frames) == 41  # the reset's frame and one per step
    assert frames[0].shape == (240, 320, 3)
    assert not our_processes()


def test_drive_writes_a_video_with_the_overlay_and_a_gif(tmp_path, render_tools, capsys):
    mp4, gif = tmp_path / "drive.mp4", tmp_path / "drive.gif"
    rc = torcs_main(["drive", "--max-steps", "100", "--render-size", "320x240",
                     "--video", str(mp4), "--video", str(gif)])  # fmt: skip
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "steps        100 / 100" in out.out
    assert f"video        {mp4} (101 frames at 50 fps" in out.out, out.out
    frames = video.read_video(mp4)
    assert len(frames) == 101 and frames[0].shape == (240, 320, 3)
    assert all(has_panel(f) for f in frames[::10]), "overlay missing"
    # the car drives: the scene below the panel changes
    assert np.abs(frames[0][120:].astype(int) - frames[-1][120:].astype(int)).mean() > 3.0
    assert len(video.read_video(gif)) == 51  # every second frame
    assert not our_processes()


def test_evaluate_records_the_gated_evaluation(tmp_path, render_tools, capsys):
    rd = tmp_path / "run"
    rc = sorl_main(["train", "--config", "configs/so-ddpg-torcs.toml", "--episodes", "3",
                    "--env-kwargs", "max_episode_steps=60", "--eval-every", "0",
                    "--progress", "false", "--run-dir", str(rd),
                    # the gate open from the first step, firing wherever D > 0: frames to mark
                    "--survival.min-terminations", "0", "--survival.gate", "threshold",
                    "--survival.threshold", "0"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    capsys.readouterr()
    mp4 = tmp_path / "eval.mp4"
    rc = sorl_main(["evaluate", str(rd), "--episodes", "1", "--gate", "--json",
                    "--video", str(mp4)])  # fmt: skip
    out = capsys.readouterr()
    assert rc == 0, out.err
    ev = json.loads(out.out)
    (v,) = ev["videos"]
    frames = video.read_video(mp4)
    assert v["frames"] == len(frames) == round(ev["mean_length"]) + 1
    assert all(has_panel(f) for f in frames)
    # every step the gate executed the avoidance action is marked, and no other
    assert 0 < v["avoid"] == ev["gate_activations"] < len(frames)
    assert sum(red_border(f) for f in frames) == v["avoid"]
    assert not our_processes()


def test_replay_drives_a_trace_again_to_a_video(tmp_path, render_tools, capsys):
    import io
    import shutil
    from pathlib import Path

    src = (Path(__file__).resolve().parents[2] / "docs" / "results" / "lineage-env-small"
           / "runs" / "ddpg-paper-a-s2-af54f59d")  # fmt: skip
    run = tmp_path / "run"
    (run / "traces").mkdir(parents=True)
    shutil.copy(src / "config.toml", run / "config.toml")
    with np.load(src / "traces" / "eval-best.npz") as z:
        t = {k: z[k][:40] for k in z.files}

    def save(trace: dict[str, np.ndarray], name: str) -> Path:
        buf = io.BytesIO()
        np.savez_compressed(buf, **trace)
        (run / "traces" / name).write_bytes(buf.getvalue())
        return run / "traces" / name

    mp4 = tmp_path / "replay.mp4"
    assert torcs_main(["replay", str(save(t, "a.npz")), "--video", str(mp4),
                       "--render-size", "320x240"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "(41 frames at 50 fps, steps 0-40)" in out and "matched" in out, out
    frames = video.read_video(mp4)
    assert len(frames) == 41 and all(has_panel(f) for f in frames[::10])
    # a trace that is not what this TORCS drives: the video is written, the drift reported
    drifted = {**t, "speed": t["speed"] + 0.5}
    assert torcs_main(["replay", str(save(drifted, "b.npz")), "--video", str(mp4),
                       "--render-size", "320x240"]) == 1  # fmt: skip
    assert "drifted" in capsys.readouterr().err
    no_actions = {k: v for k, v in t.items() if k != "action"}
    assert torcs_main(["replay", str(save(no_actions, "c.npz")), "--video", str(mp4)]) == 2
    assert "no executed actions" in capsys.readouterr().err
    assert not our_processes()
