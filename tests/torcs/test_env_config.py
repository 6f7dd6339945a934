"""``TorcsConfig``: presets, checks, and that the env built from it is the env built from keywords
(no TORCS needed: external-server envs connect only on ``reset``, to a scripted server)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from fake_scr_server import FakeScrServer, sensors

from sorl.envs.torcs import ENV_ID, register
from sorl.envs.torcs.config import PRESETS, TorcsConfig
from sorl.envs.torcs.env import LINEAGE, TorcsLaneKeepingEnv
from sorl.envs.torcs.scr import DEFAULT_ANGLES, LINEAGE_ANGLES

ROOT = Path(__file__).resolve().parents[2]
SERVER = "127.0.0.1:9"  # never contacted: these envs are not reset

#: The constructor's keyword defaults before TorcsConfig (sorl's setting).
SORL_DEFAULTS: dict[str, Any] = {
    "track": "road/g-track-1", "reward": "paper-a", "action_mode": "3d", "autogear": True,
    "max_episode_steps": 3000, "stuck_speed_kmh": 5.0, "stuck_steps": 100,
    "stuck_grace_steps": 100, "backwards_steps": 10, "fuel": False, "damage": False,
    "port": None, "reply_timeout_ms": 10000, "max_robot_timeouts": 3, "sim_timeout_s": 1.0,
    "reset_attempts": 3, "server": None, "angles": DEFAULT_ANGLES, "info_sensors": True,
    "fork_server": True, "gears": None, "start_m": 25.0, "damage_reward": None,
    "off_track": "trackpos", "off_track_reward": None, "stuck": "sorl", "backwards": "sorl",
    "render_mode": None, "render_size": (640, 480), "camera": "behind",
}  # fmt: skip


def settings(env: TorcsLaneKeepingEnv) -> dict[str, Any]:
    """The env's attributes that come from its settings, comparable across instances."""
    skip = {"config", "_np_random", "_np_random_seed", "observation_space", "action_space"}
    out = {k: v for k, v in vars(env).items() if k not in skip}
    out["spaces"] = (repr(env.observation_space), repr(env.action_space))
    out["_obs"] = env._obs.tolist()
    return out


def test_defaults_are_the_sorl_preset_and_todays_keyword_defaults() -> None:
    cfg = TorcsConfig()
    assert dataclasses.asdict(cfg) == SORL_DEFAULTS
    assert TorcsConfig.preset("sorl") == cfg and cfg.overrides() == {}
    assert cfg.gear_rule == "robot-rpm" and cfg.ray_angles == DEFAULT_ANGLES
    assert set(PRESETS) == {"sorl", "lineage"}


def test_lineage_preset_is_the_lineage_dict_and_the_recipe() -> None:
    cfg = TorcsConfig.preset("lineage")
    assert cfg.overrides() == LINEAGE == dict(PRESETS["lineage"])
    assert cfg.ray_angles == LINEAGE_ANGLES and cfg.gear_rule == "lineage-speed"
    assert (cfg.start_m, cfg.damage, cfg.damage_reward) == (100.0, True, -1.0)
    assert (cfg.off_track, cfg.off_track_reward) == ("lineage", -200.0)
    assert (cfg.stuck, cfg.backwards) == ("lineage", "lineage")
    recipe = ROOT / "experiments" / "recipes" / "torcs-lineage-env.toml"
    assert tomllib.loads(recipe.read_text())["env_kwargs"] == LINEAGE
    # a preset takes overrides, which win
    assert TorcsConfig.preset("lineage", start_m=50).start_m == 50.0
    with pytest.raises(ValueError, match="preset must be one of"):
        TorcsConfig.preset("gym_torcs")


def test_config_is_frozen_normalised_and_hashable() -> None:
    cfg = TorcsConfig(start_m=100, stuck_steps=7.0, angles=list(range(19)), render_size=[800, 600])
    assert cfg.start_m == 100.0 and isinstance(cfg.start_m, float)
    assert cfg.stuck_steps == 7 and isinstance(cfg.stuck_steps, int)
    assert cfg.angles == tuple(float(a) for a in range(19)) and cfg.render_size == (800, 600)
    assert TorcsConfig(angles="lineage").angles == "lineage"  # a name stays a name
    assert TorcsConfig(autogear=False).gear_rule == "lineage-speed"
    assert TorcsConfig(autogear=False, gears="first").gear_rule == "first"
    assert hash(cfg) == hash(cfg.replace())
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.track = "g-track-2"  # type: ignore[misc]
    assert TorcsConfig(server="localhost:3001").server_address == ("localhost", 3001)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        LINEAGE,
        {"autogear": False, "action_mode": "2d", "reward": "ddpg", "max_episode_steps": None},
        {"start_m": 50, "stuck_steps": 7.0, "reset_attempts": 2.0, "info_sensors": 0,
         "reply_timeout_ms": 1500, "angles": list(range(19)), "sim_timeout_s": 2},
    ],
)  # fmt: skip
def test_keywords_and_a_config_give_the_same_env(kw: dict[str, Any]) -> None:
    by_kw = TorcsLaneKeepingEnv(server=SERVER, **kw)
    cfg = TorcsConfig(server=SERVER, **kw)
    by_cfg = TorcsLaneKeepingEnv(cfg)
    # a config with keywords on top: the keywords win
    mixed = TorcsLaneKeepingEnv(TorcsConfig(reward="paper-b", start_m=3.0), server=SERVER, **kw)
    try:
        assert by_kw.config == by_cfg.config == cfg
        assert settings(by_kw) == settings(by_cfg)
        assert mixed.reward_name == kw.get("reward", "paper-b")
        assert mixed.start_m == float(kw.get("start_m", 3.0))
    finally:
        for env in (by_kw, by_cfg, mixed):
            env.close()


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"render_mode": "human"}, "render_mode must be None or 'rgb_array'"),
        ({"render_mode": "rgb_array", "server": SERVER}, "drop server= or render_mode="),
        ({"reward": "x"}, "reward must be one of"),
        ({"action_mode": "4d"}, "action_mode must be '3d' or '2d'"),
        ({"max_episode_steps": 0}, "max_episode_steps must be positive or None"),
        ({"sim_timeout_s": 0}, "sim_timeout_s must be positive"),
        ({"reset_attempts": 0}, "reset_attempts must be >= 1"),
        ({"gears": "auto"}, "gears must be one of"),
        ({"off_track": "x"}, "off_track must be one of"),
        ({"stuck": "x"}, "stuck must be one of"),
        ({"backwards": "x"}, "backwards must be one of"),
        ({"start_m": -1}, "start_m must be a distance >= 0"),
        ({"start_m": math.nan}, "start_m must be a distance >= 0"),
        ({"damage_reward": math.inf}, "damage_reward must be a finite number or None"),
        ({"off_track_reward": math.nan}, "off_track_reward must be a finite number or None"),
        ({"angles": "nope"}, "angles must be one of"),
        ({"server": "nope"}, "server must be 'host:port'"),
        ({"render_mode": "rgb_array", "render_size": (10, 10)}, "render_size must be"),
        ({"render_mode": "rgb_array", "camera": "nope"}, "camera must be one of"),
    ],
)
def test_a_bad_value_is_a_one_line_value_error(kw: dict[str, Any], message: str) -> None:
    for make in (lambda: TorcsConfig(**kw), lambda: TorcsLaneKeepingEnv(**kw)):
        with pytest.raises(ValueError, match=message) as exc:
            make()
        assert "\n" not in str(exc.value)


def test_an_unknown_key_is_a_one_line_type_error_naming_the_valid_ones() -> None:
    register()
    for make in (
        lambda: TorcsConfig().replace(trak="g-track-2"),
        lambda: TorcsLaneKeepingEnv(trak="g-track-2"),
        lambda: gym.make(ENV_ID, trak="g-track-2"),
    ):
        with pytest.raises(TypeError) as exc:
            make()
        msg = str(exc.value)
        assert "\n" not in msg and "unknown TORCS env setting 'trak'" in msg
        assert "did you mean 'track'?" in msg
        valid = msg.split("; valid: ")[1].split(" was raised")[0].split(", ")
        assert valid == [f.name for f in dataclasses.fields(TorcsConfig)]
    with pytest.raises(TypeError, match="config must be a TorcsConfig, a track name or None"):
        TorcsLaneKeepingEnv(3)  # type: ignore[arg-type]


def test_the_track_may_still_come_first() -> None:
    # as before the config: `sorl torcs drive` passes it so
    env = TorcsLaneKeepingEnv("g-track-2", server=SERVER, reward="ddpg")
    try:
        assert env.track == env.config.track == "g-track-2" and env.reward_name == "ddpg"
    finally:
        env.close()
    with pytest.raises(TypeError, match="the track twice"):
        TorcsLaneKeepingEnv("g-track-2", track="g-track-1")


def test_gym_make_with_keywords_and_with_a_config() -> None:
    register()
    srv = FakeScrServer(lambda i, a: sensors(speedX=100.0, angle=0.3))
    srv.wait_ready()
    address = f"127.0.0.1:{srv.port}"
    try:
        for kwargs in (
            {"server": address, "reward": "paper-b", "max_episode_steps": 5},
            {"config": TorcsConfig(server=address, reward="paper-b"), "max_episode_steps": 5},
        ):
            env = gym.make(ENV_ID, **kwargs)
            try:
                inner = env.unwrapped
                assert isinstance(inner, TorcsLaneKeepingEnv)
                assert inner.reward_name == "paper-b" and inner.max_episode_steps is None
                env.reset(seed=0)
                rewards, truncated = [], False
                while not truncated:
                    _, r, terminated, truncated, _ = env.step(np.array([0, 1, 0], np.float32))
                    assert not terminated
                    rewards.append(float(r))
                assert len(rewards) == 5
                assert rewards[0] == pytest.approx(70 * math.tanh(100 * math.cos(0.3) / 70))
            finally:
                env.close()
    finally:
        srv.close()


def test_the_split_modules_keep_every_old_import() -> None:
    from sorl.envs.torcs import env, launcher

    for name in ("GEARS", "LINEAGE", "OBS_NAMES", "REWARDS", "TERMINATIONS",
                 "TorcsLaneKeepingEnv", "python_gear"):  # fmt: skip
        assert hasattr(env, name), name
    for name in ("ROBOT", "INSTALL_HINT", "SYSTEM_LIB_DIR", "InstallPart", "TorcsInstall",
                 "TorcsLaunchError", "TorcsLauncher", "TorcsNotInstalled", "TorcsProcess",
                 "copy_local", "find_install", "free_port", "release_port", "live_processes",
                 "parts", "problems", "race_xml", "torcs_home"):  # fmt: skip
        assert hasattr(launcher, name), name
