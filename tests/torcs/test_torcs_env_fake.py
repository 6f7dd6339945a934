"""TorcsLaneKeepingEnv logic against a scripted SCR server (no TORCS needed)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from fake_scr_server import FakeScrServer, sensors

from sorl.envs.torcs.env import OBS_NAMES, TorcsLaneKeepingEnv, python_gear


def run(script: Callable[[int, Any], Any], n: int = 10_000, action=(0.0, 1.0, 0.0),
        **kw: Any) -> tuple[list[tuple], FakeScrServer]:
    srv = FakeScrServer(script)
    srv.wait_ready()
    env = TorcsLaneKeepingEnv(server=f"127.0.0.1:{srv.port}", **kw)
    try:
        env.reset()
        out = []
        for _ in range(n):
            obs, r, term, trunc, info = env.step(np.array(action, np.float32))
            out.append((obs, r, term, trunc, info))
            if term or trunc:
                break
        return out, srv
    finally:
        env.close()
        srv.close()


def test_spaces_and_scaling() -> None:
    s = sensors(angle=math.pi / 4, speedX=150.0, trackPos=0.5, rpm=5000.0,
                wheelSpinVel=[50.0] * 4, track=[100.0] * 19)  # fmt: skip
    out, _ = run(lambda i, a: s, n=1)
    obs = out[0][0]
    assert obs.shape == (29,) and obs.dtype == np.float32 and len(OBS_NAMES) == 29
    assert obs[0] == pytest.approx(0.25) and obs[1] == pytest.approx(0.5)
    assert obs[20] == pytest.approx(0.5) and obs[21] == pytest.approx(0.5)
    assert obs[25] == pytest.approx(0.5) and obs[28] == pytest.approx(0.5)
    env = TorcsLaneKeepingEnv(server="127.0.0.1:9")
    assert env.observation_space.contains(obs)
    assert env.observation_space.low[1] == pytest.approx(-1 / 200)
    assert env.observation_space.high[20] == np.inf  # trackPos is unbounded off the track
    assert env.action_space.shape == (3,)
    assert TorcsLaneKeepingEnv(server="127.0.0.1:9", action_mode="2d").action_space.shape == (2,)
    env.close()


@pytest.mark.parametrize(
    ("reward", "expected"),
    [
        ("paper-a", 100 * math.cos(0.3)),
        ("paper-b", 70 * math.tanh(100 * math.cos(0.3) / 70)),
        ("ddpg", 100 * math.cos(0.3) - abs(100 * math.sin(0.3)) - 100 * 0.2),
    ],
)
def test_rewards(reward: str, expected: float) -> None:
    out, _ = run(lambda i, a: sensors(speedX=100.0, angle=0.3, trackPos=-0.2), n=1,
                 reward=reward)  # fmt: skip
    assert out[0][1] == pytest.approx(expected, rel=1e-6)


def test_off_track() -> None:
    out, _ = run(lambda i, a: sensors(speedX=50.0, trackPos=0.15 * i))
    assert out[-1][2] and out[-1][4]["termination"] == "off_track" and len(out) == 7


def test_collision_flag_and_damage() -> None:
    out, _ = run(lambda i, a: sensors(speedX=50.0, collision=4.0 if i == 3 else 0.0))
    assert out[-1][4]["termination"] == "collision" and len(out) == 3
    out, _ = run(lambda i, a: sensors(speedX=50.0, damage=10.0 if i >= 5 else 0.0))
    assert out[-1][4]["termination"] == "collision" and len(out) == 5


def test_stuck_after_grace() -> None:
    out, _ = run(lambda i, a: sensors(speedX=1.0), stuck_steps=20, stuck_grace_steps=50)
    assert out[-1][4]["termination"] == "stuck" and len(out) == 51
    out, _ = run(lambda i, a: sensors(speedX=1.0 if i > 30 else 20.0), stuck_steps=20,
                 stuck_grace_steps=10)  # fmt: skip
    assert out[-1][4]["termination"] == "stuck" and len(out) == 50


def test_backwards() -> None:
    out, _ = run(lambda i, a: sensors(speedX=30.0, angle=2.5 if i > 4 else 0.0))
    assert out[-1][4]["termination"] == "backwards" and len(out) == 14
    # Facing backwards while stopped is not "backwards" (it will become "stuck").
    out, _ = run(lambda i, a: sensors(speedX=0.0, angle=3.0), n=50)
    assert not any(o[2] for o in out)


def test_time_limit_and_race_end() -> None:
    out, _ = run(lambda i, a: sensors(speedX=50.0), max_episode_steps=25)
    assert out[-1][3] and not out[-1][2] and out[-1][4]["termination"] == "time_limit"
    assert len(out) == 25
    out, _ = run(lambda i, a: sensors(speedX=50.0) if i < 7 else None)
    assert out[-1][2] and out[-1][4]["termination"] == "race_ended" and len(out) == 7


def test_actions_sent_2d_and_python_gear() -> None:
    _out, srv = run(lambda i, a: sensors(speedX=95.0), n=3, action=(0.5, -0.5), action_mode="2d")
    a = srv.actions[-1]
    assert a["steer"] == 0.5 and a["accel"] == 0 and a["brake"] == 0.5
    # External SCR servers cannot shift: the env does, by speed.
    assert a["gear"] == python_gear(95.0) == 3 and "autogear" not in a
    assert [python_gear(v) for v in (0, 49, 51, 100, 139, 150, 300)] == [1, 1, 2, 3, 4, 5, 6]


def test_reset_restarts_external_server() -> None:
    srv = FakeScrServer(lambda i, a: sensors(speedX=50.0))
    srv.wait_ready()
    env = TorcsLaneKeepingEnv(server=f"127.0.0.1:{srv.port}")
    try:
        for _ in range(3):
            env.reset()
            for _ in range(5):
                env.step(np.zeros(3, np.float32))
        assert srv.restarts == 2 and srv.inits == 3
    finally:
        env.close()
        srv.close()


def test_silent_server_is_a_sim_failure() -> None:
    def script(i: int, a: Any) -> Any:
        if i == 5:
            time.sleep(1.2)  # hangs, like a stopped simulator
        return sensors(speedX=50.0)

    t0 = time.monotonic()
    out, _ = run(script, sim_timeout_s=0.5)
    info = out[-1][4]
    assert out[-1][3] and info["sim_failure"] == "no_reply" and len(out) == 5
    assert time.monotonic() - t0 < 3.0


def test_garbled_counted() -> None:
    out, _ = run(lambda i, a: b"(junk" if i == 2 else sensors(speedX=50.0), n=6)
    assert out[-1][4]["garbled"] == 1 and not any(o[3] for o in out)


def test_step_before_reset_and_bad_args() -> None:
    env = TorcsLaneKeepingEnv(server="127.0.0.1:9")
    with pytest.raises(RuntimeError):
        env.step(np.zeros(3))
    for bad in ({"reward": "x"}, {"action_mode": "4d"}, {"server": "nope"}):
        with pytest.raises(ValueError):
            TorcsLaneKeepingEnv(**{"server": "127.0.0.1:9", **bad})
