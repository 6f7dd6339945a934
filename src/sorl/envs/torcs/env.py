"""``TorcsLaneKeepingEnv``: lane keeping in the real TORCS simulator, through sorlbridge.

One TORCS race per episode: the first ``reset`` launches ``torcs-bin`` on the instance's own UDP
port (~15-35 ms); its robot then serves races as a fork server, so that each later ``reset`` ends
the race and starts the next from a copy of the launched process at the start of its race (~2
ms; ``fork_server=False`` relaunches instead). Every ``step`` is one UDP request/reply with the
robot (0.02 s of simulated time; 0.022 s after the start countdown, see docs/torcs.md). A dead
or silent simulator is detected within ``sim_timeout_s``, killed, and reported as a truncation
with ``info["sim_failure"]``; one that dies before the first observation of an episode is
relaunched by ``reset`` itself.

``render_mode="rgb_array"`` races in a real TORCS window under Xvfb instead (:mod:`sorl.envs.
torcs.render`): each ``reset`` starts a windowed race with the same settings (a few seconds),
the race runs at TORCS's real-time pace, and ``render()`` returns the window as an RGB array,
so that ``gymnasium.wrappers.RecordVideo`` works unchanged. ``render_mode=None``, the default,
is the headless race and never touches that code.

The settings are a :class:`~sorl.envs.torcs.config.TorcsConfig` (checked there); the simulator
side (launch, relaunch, failure detection) is :mod:`sorl.envs.torcs.simulator`.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sorl.envs.torcs.config import GEARS, LINEAGE, REWARDS, TERMINATIONS, TorcsConfig
from sorl.envs.torcs.scr import ScrClosed
from sorl.envs.torcs.simulator import SimFailure, SimulatorLink, python_gear

__all__ = [
    "GEARS",
    "LINEAGE",
    "OBS_NAMES",
    "REWARDS",
    "TERMINATIONS",
    "TorcsConfig",
    "TorcsLaneKeepingEnv",
    "python_gear",
]

log = logging.getLogger(__name__)

#: Names of the 29 observation entries, in order.
OBS_NAMES: tuple[str, ...] = (
    "angle",
    *(f"track{i}" for i in range(19)),
    "trackPos",
    "speedX",
    "speedY",
    "speedZ",
    *(f"wheelSpinVel{i}" for i in range(4)),
    "rpm",
)

#: Divisors turning the raw sensors into the observation (the common TORCS DDPG scaling).
_SCALE = np.array([math.pi] + [200.0] * 19 + [1.0] + [300.0] * 3 + [100.0] * 4 + [10000.0])
_INV_SCALE = (1.0 / _SCALE).astype(np.float64)


class TorcsLaneKeepingEnv(SimulatorLink, gym.Env[np.ndarray, np.ndarray]):
    """Keep the car on the track and go fast, in real TORCS (default ``road/g-track-1``).

    **Observation** (29 float32): ``angle/π``; 19 range finders ``track/200`` (-1/200 when off
    track); ``trackPos`` (0 centre, ±1 edges, beyond ±1 off track — unbounded); ``speedX``,
    ``speedY``, ``speedZ`` /300 (km/h); 4 ``wheelSpinVel``/100 (rad/s); ``rpm``/10000. Bounds are
    the sensors' real ranges: only angle, range finders and rpm ≥ 0 are bounded.
    ``info["sensors"]`` holds every raw SCR field (protocol names and units).

    **Action**: ``"3d"`` ``[steer, accel, brake]`` in [-1,1]×[0,1]×[0,1]; ``"2d"``
    ``[steer, accel−brake]`` in [-1,1]² (positive: throttle, negative: brake). Out-of-range
    values are clipped. Gears: the robot shifts (``autogear=True``); else, and always for
    external SCR servers, the env shifts by speed (:func:`python_gear`); ``gears`` names the
    choice.

    **Reward** (v_x = speedX in km/h, θ = angle to the track axis): ``"paper-a"`` v_x cos θ;
    ``"paper-b"`` 70 tanh(v_x cos θ / 70); ``"ddpg"`` v_x cos θ − |v_x sin θ| − v_x |trackPos|.

    **Termination** (``info["termination"]``): ``"off_track"`` |trackPos| > 1 (``off_track=
    "lineage"``: or any range finder < 0); ``"stuck"`` speedX < ``stuck_speed_kmh`` for
    ``stuck_steps`` steps after the first ``stuck_grace_steps`` (``stuck="lineage"``: one step
    of progress v_x cos θ below ``stuck_speed_kmh`` after step ``stuck_grace_steps`` + 1, as
    gym_torcs tests it); ``"collision"`` contact flags or
    a damage increase; ``"backwards"`` |angle| > π/2 while moving faster than
    ``stuck_speed_kmh`` for ``backwards_steps`` steps (``backwards="lineage"``: one step of
    cos θ < 0 at any speed); ``"race_ended"`` TORCS ended the race (``***shutdown***``).

    **The lineage's setting**: every option with a lineage value reproduces the TORCS setting
    of the paper's code lineage (DDPG-Keras-Torcs / gym_torcs); :data:`LINEAGE` lists them,
    and ``TorcsConfig.preset("lineage")`` or ``gym.make(ENV_ID, **LINEAGE)`` runs it. The
    defaults (the ``"sorl"`` preset) are sorl's earlier setting, kept so that committed runs
    stay what they are.

    **Truncation**: at ``max_episode_steps`` (``info["termination"] = "time_limit"``), or when the
    simulator fails (``info["sim_failure"]``: ``"process_died"``, ``"no_reply"``, or
    ``"client_timeout"`` when the robot ended the race because ``step`` paused too long); the next
    ``reset`` relaunches it. ``max_episode_steps`` defaults to 3000 steps (~66 s simulated),
    about one lap at ~110 km/h: a car at moderate speed must then pass the sharp left ~980 m
    from the start, where learners leave the track, before it counts as having survived (a
    1500-step limit let slow cars "survive" without ever reaching it). Created with
    ``gym.make``, the limit is Gymnasium's ``TimeLimit`` (``max_episode_steps`` argument of
    ``gym.make``) and truncations carry ``info["termination"] = None``.

    Args:
        config: the settings (None: the defaults); :class:`~sorl.envs.torcs.config.TorcsConfig`
            documents each. A string is the track, as the first positional argument was.
        **overrides: settings by name, on top of ``config`` (``track=..., reward=...``, the
            keywords ``gym.make`` and ``env_kwargs`` pass); an unknown name raises
            ``TypeError`` naming the valid ones, a bad value ``ValueError``.
    """

    # 50 frames per second: one frame per 0.02 s control step, the simulator's own time.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 -- Gymnasium's

    def __init__(self, config: TorcsConfig | str | None = None, **overrides: Any) -> None:
        if isinstance(config, str):  # the track, the first positional argument before configs
            if "track" in overrides:
                raise TypeError("TorcsLaneKeepingEnv got the track twice (positionally and "
                                "as track=); pass one")  # fmt: skip
            config, overrides = None, {"track": config, **overrides}
        if config is None:
            config = TorcsConfig()
        elif not isinstance(config, TorcsConfig):
            raise TypeError("config must be a TorcsConfig, a track name or None, not "
                            f"{type(config).__name__}; or pass settings by keyword")  # fmt: skip
        cfg = self.config = config.replace(**overrides)
        self._apply(cfg)
        self._make_spaces(cfg.action_mode)
        self.render_mode = cfg.render_mode
        self._connect(cfg)
        self._sensors: dict[str, Any] = {}
        self._obs = np.zeros(29, np.float32)
        self._steps = 0
        self._slow = 0
        self._back = 0
        self._damage = 0.0
        self._done = True
        self.garbled = 0  #: malformed datagrams ignored over the env's life
        self.sim_failures = 0  #: simulator deaths/hangs survived
        self.episodes = 0
        self.last_reset_ms = math.nan  #: wall time of the last reset

    # -- helpers ----------------------------------------------------------------------------
    def _apply(self, cfg: TorcsConfig) -> None:
        # Plain attributes rather than self.config lookups: finish_step reads them every step.
        self.gears = cfg.gear_rule
        self.start_m = cfg.start_m
        self.damage_reward = cfg.damage_reward
        self.off_track = cfg.off_track
        self.off_track_reward = cfg.off_track_reward
        self.stuck = cfg.stuck
        self.backwards = cfg.backwards
        self.reset_attempts = cfg.reset_attempts
        self.reward_name = cfg.reward
        self.action_mode = cfg.action_mode
        self.max_episode_steps = cfg.max_episode_steps
        self.stuck_speed_kmh = cfg.stuck_speed_kmh
        self.stuck_steps = cfg.stuck_steps
        self.stuck_grace_steps = cfg.stuck_grace_steps
        self.backwards_steps = cfg.backwards_steps
        self.sim_timeout_s = cfg.sim_timeout_s
        self.angles = cfg.ray_angles
        self.info_sensors = cfg.info_sensors
        self.reply_timeout_s = cfg.reply_timeout_s
        self._last_step_t = 0.0
        self._last_action = (0.0, 0.0, 0.0)
        self._paused = False

    def _make_spaces(self, action_mode: str) -> None:
        inf = np.inf
        low = np.array([-1.0] + [-1 / 200] * 19 + [-inf] * 8 + [0.0], dtype=np.float32)
        high = np.array([1.0] + [1.0] * 19 + [inf] * 8 + [inf], dtype=np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        if action_mode == "3d":
            self.action_space = gym.spaces.Box(
                np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32), dtype=np.float32
            )
        else:
            self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def _observe(self, s: dict[str, Any]) -> np.ndarray:
        raw = [s["angle"], *s["track"], s["trackPos"], s["speedX"], s["speedY"], s["speedZ"]]
        raw.extend(s["wheelSpinVel"])
        raw.append(s["rpm"])
        return (np.array(raw) * _INV_SCALE).astype(np.float32)

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a fresh race. TORCS is deterministic, so ``seed`` only seeds ``np_random``."""
        super().reset(seed=seed)
        t0 = time.perf_counter()
        s = self._start_race()
        self.last_reset_ms = (time.perf_counter() - t0) * 1000.0
        self._sensors = s
        self._obs = self._observe(s)
        self._steps = self._slow = self._back = 0
        self._damage = float(s.get("damage", 0.0))
        self._last_action = (0.0, 0.0, 0.0)
        self._last_step_t = time.monotonic()
        self._done = False
        self.episodes += 1
        return self._obs, {"sensors": s, "reset_ms": self.last_reset_ms, "port": self.port}

    def render(self) -> np.ndarray | None:
        """The TORCS window now, uint8 (height, width, 3), with ``render_mode="rgb_array"``;
        None without a render mode (Gymnasium's convention)."""
        if self.render_mode is None:
            return None
        if self._window is None or self._window.x is None:
            raise RuntimeError("call reset() before render(): the window opens with the race")
        return np.asarray(self._window.x.grab(), dtype=np.uint8)

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """One control step (0.02 s of simulated time)."""
        self.send_action(action)
        return self.finish_step()

    def send_action(self, action: np.ndarray) -> None:
        """First half of :meth:`step`: send the action (the simulator then runs the step).

        With :meth:`finish_step`, lets one process overlap the steps of several instances
        (see :func:`sorl.envs.torcs.vector.make_vec` ``mode="pipelined"``).
        """
        if self._done or self._client is None:
            raise RuntimeError("call reset() before step() (the episode is over)")
        if self.action_mode == "3d":
            steer, accel, brake = float(action[0]), float(action[1]), float(action[2])
        else:
            steer, pedal = float(action[0]), float(action[1])
            accel, brake = (pedal, 0.0) if pedal > 0.0 else (0.0, -pedal)
        if not (math.isfinite(steer) and math.isfinite(accel) and math.isfinite(brake)):
            raise ValueError(f"non-finite action {action!r}")
        self._last_action = (steer, accel, brake)
        now = time.monotonic()
        # The robot applied the last action by itself if we paused longer than its timeout.
        paused = now - self._last_step_t > self.reply_timeout_s
        self._last_step_t = now
        self._client.send_action(steer, accel, brake, **self._action_kw())
        self._paused = paused

    def finish_step(self) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Second half of :meth:`step`: wait for the observation and score it."""
        paused = self._paused
        info: dict[str, Any] = {}
        try:
            s = self._recv()
        except ScrClosed:
            self._done = True
            if paused and self._server is None:
                # The robot gave up on us: not the agent's doing, so a truncation.
                self.sim_failures += 1
                self._kill()
                info.update(termination=None, sim_failure="client_timeout", sensors=self._sensors)
                return self._obs, 0.0, False, True, self._info(info)
            info.update(termination="race_ended", sensors=self._sensors)
            return self._obs, 0.0, True, False, self._info(info)
        except SimFailure as exc:
            self._done = True
            self.sim_failures += 1
            output = self._proc.output(600) if self._proc is not None else ""
            if self._proc is not None and not self._proc.alive():
                output = f"exit status {self._proc.proc.returncode}; " + output
            elif self._proc is not None and not self._proc.racing():
                output = "the forked race died; " + output
            log.warning(
                "TORCS %s on port %d (relaunching on reset): %s", exc.reason, self.port, output
            )
            self._kill()
            info.update(termination=None, sim_failure=exc.reason, sensors=self._sensors)
            return self._obs, 0.0, False, True, self._info(info)
        self._sensors = s
        self._steps += 1
        obs = self._obs = self._observe(s)

        angle = s["angle"]
        vx = s["speedX"]
        pos = s["trackPos"]
        along = vx * math.cos(angle)
        if self.reward_name == "paper-a":
            reward = along
        elif self.reward_name == "paper-b":
            reward = 70.0 * math.tanh(along / 70.0)
        else:
            reward = along - abs(vx * math.sin(angle)) - vx * abs(pos)

        termination = None
        damage = s.get("damage", 0.0)
        if self.damage_reward is not None and damage > self._damage:
            reward = self.damage_reward  # the lineage's collision penalty
        if abs(pos) > 1.0 or (self.off_track == "lineage" and min(s["track"]) < 0.0):
            termination = "off_track"
            if self.off_track_reward is not None:
                reward = self.off_track_reward
        else:
            if s.get("collision", 0.0) or damage > self._damage:
                termination = "collision"
            self._damage = damage
        if termination is None:
            if self.stuck == "sorl":
                self._slow = self._slow + 1 if vx < self.stuck_speed_kmh else 0
                if self._steps > self.stuck_grace_steps and self._slow >= self.stuck_steps:
                    termination = "stuck"
            else:
                # gym_torcs counts its steps from 0 and tests before counting this one; its
                # progress is v_x cos θ, the paper's reward A (DDPG-Keras-Torcs's commented-out
                # copy would take its own reward, which also falls with |trackPos|)
                late = self._steps > self.stuck_grace_steps + 1
                if late and along < self.stuck_speed_kmh:
                    termination = "stuck"
            if self.backwards == "sorl":
                moving_back = abs(angle) > math.pi / 2 and abs(vx) > self.stuck_speed_kmh
                self._back = self._back + 1 if moving_back else 0
                if self._back >= self.backwards_steps:
                    termination = "backwards"
            elif math.cos(angle) < 0.0:
                termination = "backwards"
        terminated = termination is not None
        truncated = False
        limit = self.max_episode_steps
        if not terminated and limit is not None and self._steps >= limit:
            truncated = True
            termination = "time_limit"
        self._done = terminated or truncated
        info["termination"] = termination
        if self.info_sensors:
            info["sensors"] = s
        return obs, reward, terminated, truncated, self._info(info)

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        info["steps"] = self._steps
        info["distance"] = float(self._sensors.get("distRaced", 0.0))
        garbled = self.garbled + (self._client.stats.garbled if self._client else 0)
        if garbled:
            info["garbled"] = garbled
        return info

    def close(self) -> None:
        """Kill the simulator and free the port and temp dir (idempotent)."""
        if self._server is not None and self._client is not None:
            self._client.close()
            self._client = None
        self._kill()
        if self._launcher is not None:
            self._launcher.close()
        self._done = True
        super().close()

    def __del__(self) -> None:  # the launcher's finalizers also cover this
        # plain try: at interpreter exit module globals such as contextlib may already be None
        try:  # noqa: SIM105
            self.close()
        except Exception:
            pass
