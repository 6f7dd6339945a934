"""Each option of the lineage's TORCS setting changes what it says, on the real TORCS.

The setting of the paper's code lineage (gym_torcs / DDPG-Keras-Torcs) differs from sorl's
earlier default in range-finder angles, start, gears, damage and termination rules
(docs/survival.md, deviations table); the defaults keep the earlier behaviour.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sorl.envs.torcs.controllers import pcontroller
from sorl.envs.torcs.env import LINEAGE, TorcsLaneKeepingEnv
from sorl.envs.torcs.launcher import TorcsLauncher
from sorl.envs.torcs.scr import DEFAULT_ANGLES, LINEAGE_ANGLES

pytestmark = pytest.mark.torcs

LAP = 2057.0  # g-track-1


def first_sensors(**kw: Any) -> dict[str, Any]:
    env = TorcsLaneKeepingEnv(**kw)
    try:
        return env.reset()[1]["sensors"]
    finally:
        env.close()


def drive(policy, n: int = 3000, **kw: Any) -> list[tuple[float, bool, bool, dict]]:
    env = TorcsLaneKeepingEnv(max_episode_steps=n, **kw)
    out = []
    try:
        _, info = env.reset()
        for _ in range(n):
            _obs, r, term, trunc, info = env.step(policy(info["sensors"]))
            out.append((float(r), term, trunc, info))
            if term or trunc:
                break
    finally:
        env.close()
    return out


def test_lineage_angles_are_what_the_robot_measures() -> None:
    scr = first_sensors()
    lin = first_sensors(angles="lineage")
    # the same car at the same place: the rays both sets share read the same distance
    for i, a in enumerate(LINEAGE_ANGLES):
        if a in DEFAULT_ANGLES:
            assert lin["track"][i] == pytest.approx(scr["track"][DEFAULT_ANGLES.index(a)], abs=0.05)
    # and the dense rays ahead are new measurements: between the 0 and the ±45 degree rays
    ahead = lin["track"][1:18]
    assert min(ahead) >= min(lin["track"][0], lin["track"][18]) - 0.05
    assert len(set(np.round(ahead, 2))) > 3


def test_start_m_moves_the_car_back() -> None:
    near = first_sensors()
    far = first_sensors(start_m=100.0)
    assert near["distRaced"] == far["distRaced"] == 0.0
    # TORCS places the car start_m before the line: distFromStart is the lap length less it
    assert near["distFromStart"] == pytest.approx(LAP - 25.0, abs=1.0)
    assert far["distFromStart"] == pytest.approx(LAP - 100.0, abs=1.0)


@pytest.mark.parametrize(("gears", "expected"), [("lineage-speed", 4), ("first", 1)])
def test_gear_at_120_kmh(gears: str, expected: int) -> None:
    def hold(s: dict[str, Any]) -> np.ndarray:
        return pcontroller(s, 125.0)

    steps = drive(hold, 1500, gears=gears)
    at = [i["sensors"]["gear"] for _, _, _, i in steps if 119.0 < i["sensors"]["speedX"] < 121.0]
    if gears == "first":  # first gear tops out below 120 km/h: it is held whatever the speed
        at = [i["sensors"]["gear"] for _, _, _, i in steps[100:]]
    assert at and set(at) == {expected}


def test_robot_shifts_by_rpm_by_default() -> None:
    steps = drive(lambda s: pcontroller(s, 125.0), 1500)
    at = {i["sensors"]["gear"] for _, _, _, i in steps if 119.0 < i["sensors"]["speedX"] < 121.0}
    assert at and 4 not in at  # the robot's rpm rule is in 3rd at 120 km/h on car1-trb1


def _wall_damage(damage: bool) -> float:
    """Full throttle, steering right, into the barrier: TORCS's damage counter afterwards."""
    launcher = TorcsLauncher("g-track-1", damage=damage)
    try:
        _proc, client = launcher.launch()
        s = client.recv_obs(2.0)
        for _ in range(900):
            client.send_action(-0.4 if s["distRaced"] > 15 else 0.0, 1.0, 0.0, autogear=True)
            s = client.recv_obs(2.0)
        client.close()
        return float(s["damage"])
    finally:
        launcher.close()


def test_damage_is_counted_only_when_on() -> None:
    assert _wall_damage(damage=True) > 0.0
    assert _wall_damage(damage=False) == 0.0


def test_lineage_off_track_rule_and_reward() -> None:
    steps = drive(lambda s: np.array([1.0, 0.6, 0.0], np.float32), 1000, off_track="lineage",
                  off_track_reward=-200.0)  # fmt: skip
    r, term, _, info = steps[-1]
    assert term and info["termination"] == "off_track" and r == -200.0
    assert all(r > -200.0 for r, *_ in steps[:-1])
    # a range finder below 0 counts already: never later than the trackPos rule
    later = drive(lambda s: np.array([1.0, 0.6, 0.0], np.float32), 1000)
    assert len(steps) <= len(later) and later[-1][0] > -200.0


def test_lineage_stuck_rule_is_one_slow_step_after_step_101() -> None:
    still = drive(lambda s: np.zeros(3, np.float32), 1000, stuck="lineage")
    assert still[-1][3]["termination"] == "stuck" and len(still) == 102
    sorl = drive(lambda s: np.zeros(3, np.float32), 1000)
    assert sorl[-1][3]["termination"] == "stuck" and len(sorl) == 101


def test_the_lineage_setting_drives_a_lap() -> None:
    """The whole setting (LINEAGE) with the proportional lane keeper at 80 km/h: it survives
    3000 steps, so that the setting leaves a slow, careful car alive."""
    steps = drive(lambda s: pcontroller(s, 80.0), 3000, **LINEAGE)
    assert not steps[-1][1] and steps[-1][2] and len(steps) == 3000
    assert steps[-1][3]["sensors"]["damage"] == 0.0
