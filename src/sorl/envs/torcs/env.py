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
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from sorl.envs.torcs.scr import DEFAULT_ANGLES, ScrClient, ScrClosed, ScrTimeout, resolve_angles
from sorl.errors import SimulatorError

__all__ = [
    "GEARS",
    "LINEAGE",
    "OBS_NAMES",
    "REWARDS",
    "TERMINATIONS",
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

REWARDS = ("paper-a", "paper-b", "ddpg")
TERMINATIONS = ("off_track", "stuck", "collision", "backwards", "race_ended")
#: Who shifts: ``robot-rpm`` sorl's robot by engine speed; ``lineage-speed`` by speed as
#: DDPG-Keras-Torcs does (:func:`python_gear`); ``first`` gear 1 throughout (gym_torcs).
GEARS = ("robot-rpm", "lineage-speed", "first")

#: The paper's code lineage's TORCS setting, option by option (docs/survival.md, deviations
#: table; ``experiments/recipes/torcs-lineage-env.toml`` sets the same).
LINEAGE: dict[str, Any] = {
    "angles": "lineage",
    "start_m": 100.0,
    "gears": "lineage-speed",
    "damage": True,
    "damage_reward": -1.0,
    "off_track": "lineage",
    "off_track_reward": -200.0,
    "stuck": "lineage",
    "backwards": "lineage",
}


def python_gear(speed_kmh: float) -> int:
    """DDPG-Keras-Torcs's gearbox: gear 2-6 above 50/80/110/140/170 km/h, else 1 (also used
    for SCR servers that cannot shift)."""
    gear = 1
    for top in (50.0, 80.0, 110.0, 140.0, 170.0):
        if speed_kmh > top:
            gear += 1
    return gear


class TorcsLaneKeepingEnv(gym.Env[np.ndarray, np.ndarray]):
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

    **The lineage's setting**: every option below with a lineage value reproduces the TORCS
    setting of the paper's code lineage (DDPG-Keras-Torcs / gym_torcs); :data:`LINEAGE` lists
    them, and ``gym.make(ENV_ID, **LINEAGE)`` runs it. The defaults are sorl's earlier setting,
    kept so that committed runs stay what they are.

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
        track: ``category/name`` or bare name of an installed track.
        reward: ``"paper-a"``, ``"paper-b"`` or ``"ddpg"``.
        action_mode: ``"3d"`` or ``"2d"``.
        autogear: let the robot shift gears (else the env shifts by speed); ``gears`` wins.
        gears: ``"robot-rpm"``, ``"lineage-speed"`` or ``"first"`` (:data:`GEARS`; None: from
            ``autogear``).
        max_episode_steps: the max-allowed step n_max (None: no limit of the env's own).
        stuck_speed_kmh, stuck_steps, stuck_grace_steps: the stuck rule.
        backwards_steps: how long the car may move facing backwards.
        fuel, damage: keep TORCS's fuel consumption and damage on (the lineage: damage on).
        damage_reward: the step's reward when the damage grew (the lineage: -1; None: the
            reward as computed).
        start_m: how far before the start line the car starts, m (the lineage: 100).
        off_track: ``"trackpos"`` (|trackPos| > 1) or ``"lineage"`` (or a range finder < 0).
        off_track_reward: the reward of the step that left the track (the lineage: -200;
            None: the reward as computed).
        stuck: ``"sorl"`` (``stuck_steps`` slow steps) or ``"lineage"`` (one step of low
            progress); both after ``stuck_grace_steps``.
        backwards: ``"sorl"`` (``backwards_steps`` steps moving backwards) or ``"lineage"``
            (one step facing backwards, at any speed).
        port: the robot's UDP port (None: a free one per instance).
        reply_timeout_ms: how long the robot waits for each action before applying the last one
            (so the longest pause between two ``step`` calls that changes nothing).
        max_robot_timeouts: after that many unanswered observations in a row the robot ends the
            race (0: never); such an end is reported as ``sim_failure="client_timeout"``.
        sim_timeout_s: silence after which the simulator counts as hung.
        reset_attempts: launches ``reset`` tries when the simulator dies or hangs before its
            first observation (each counts in ``sim_failures``); then it raises
            :class:`~sorl.errors.SimulatorError`.
        server: ``"host:port"`` of an already running SCR server (e.g. the SCR-patched TORCS of
            gym_torcs, ``"127.0.0.1:3001"``) instead of launching TORCS; ``reset`` then asks it
            to restart the race (``meta 1``).
        angles: the 19 range-finder angles (degrees) sent in the handshake, or a name:
            ``"scr"`` (-90 ... 90, the default) or ``"lineage"`` (-45 ... 45, dense ahead).
        info_sensors: put the raw sensors in ``info["sensors"]`` at every step (False saves
            the vector envs the cost of batching them).
        fork_server: start each race after the first from a fork of the launched TORCS, made
            at the start of its race, instead of relaunching (~2 ms against ~13-15 ms; the same
            episodes bit for bit, docs/torcs.md). A failure falls back to a relaunch.
        render_mode: None (headless) or ``"rgb_array"``: race in a TORCS window under Xvfb
            (scripts/install-render.sh) whose frame ``render()`` returns, uint8 (H, W, 3).
        render_size: ``(width, height)`` of that window.
        camera: its camera (:data:`sorl.envs.torcs.render.CAMERAS` or ``"LIST/INDEX"``).
    """

    # 50 frames per second: one frame per 0.02 s control step, the simulator's own time.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012 -- Gymnasium's

    def __init__(
        self,
        track: str = "road/g-track-1",
        reward: str = "paper-a",
        action_mode: str = "3d",
        autogear: bool = True,
        max_episode_steps: int | None = 3000,
        stuck_speed_kmh: float = 5.0,
        stuck_steps: int = 100,
        stuck_grace_steps: int = 100,
        backwards_steps: int = 10,
        fuel: bool = False,
        damage: bool = False,
        port: int | None = None,
        reply_timeout_ms: int = 10000,
        max_robot_timeouts: int = 3,
        sim_timeout_s: float = 1.0,
        reset_attempts: int = 3,
        server: str | None = None,
        angles: str | tuple[float, ...] = DEFAULT_ANGLES,
        info_sensors: bool = True,
        fork_server: bool = True,
        gears: str | None = None,
        start_m: float = 25.0,
        damage_reward: float | None = None,
        off_track: str = "trackpos",
        off_track_reward: float | None = None,
        stuck: str = "sorl",
        backwards: str = "sorl",
        render_mode: str | None = None,
        render_size: tuple[int, int] = (640, 480),
        camera: str = "behind",
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        if render_mode is not None and server is not None:
            raise ValueError("render_mode='rgb_array' races in a TORCS window of its own; it "
                             "cannot render an external server (drop server= or render_mode=)")
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, not {reward!r}")
        if action_mode not in ("3d", "2d"):
            raise ValueError(f"action_mode must be '3d' or '2d', not {action_mode!r}")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError("max_episode_steps must be positive or None")
        if sim_timeout_s <= 0:
            raise ValueError("sim_timeout_s must be positive")
        if reset_attempts < 1:
            raise ValueError("reset_attempts must be >= 1")
        if gears is None:
            gears = "robot-rpm" if autogear else "lineage-speed"
        for name, value, allowed in (
            ("gears", gears, GEARS),
            ("off_track", off_track, ("trackpos", "lineage")),
            ("stuck", stuck, ("sorl", "lineage")),
            ("backwards", backwards, ("sorl", "lineage")),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, not {value!r}")
        if not (math.isfinite(float(start_m)) and float(start_m) >= 0):
            raise ValueError(f"start_m must be a distance >= 0 in metres, not {start_m!r}")
        for name, r in (("damage_reward", damage_reward), ("off_track_reward", off_track_reward)):
            if r is not None and not math.isfinite(float(r)):
                raise ValueError(f"{name} must be a finite number or None, not {r!r}")
        angles = resolve_angles(angles)
        self.gears = gears
        self.start_m = float(start_m)
        self.damage_reward = None if damage_reward is None else float(damage_reward)
        self.off_track = off_track
        self.off_track_reward = None if off_track_reward is None else float(off_track_reward)
        self.stuck = stuck
        self.backwards = backwards
        self.reset_attempts = int(reset_attempts)
        self.reward_name = reward
        self.action_mode = action_mode
        self.max_episode_steps = max_episode_steps
        self.stuck_speed_kmh = float(stuck_speed_kmh)
        self.stuck_steps = int(stuck_steps)
        self.stuck_grace_steps = int(stuck_grace_steps)
        self.backwards_steps = int(backwards_steps)
        self.sim_timeout_s = float(sim_timeout_s)
        self.angles = tuple(angles)
        self.info_sensors = bool(info_sensors)
        self.reply_timeout_s = reply_timeout_ms / 1000.0
        self._last_step_t = 0.0
        self._last_action = (0.0, 0.0, 0.0)
        self._paused = False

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

        self.render_mode = render_mode
        self._launcher: Any = None
        self._server: tuple[str, int] | None = None
        self._window: Any = None  # the windowed race (render_mode="rgb_array")
        self._window_kw: dict[str, Any] = {}
        #: screenshots of the menus a failed windowed start passed (PIL images)
        self.menu_frames: list[Any] = []
        if render_mode is not None:
            self._window_kw = self._windowed(
                track, render_size, camera, fuel=fuel, damage=damage, start_m=self.start_m,
                reply_timeout_ms=reply_timeout_ms, max_timeouts=max_robot_timeouts,
            )  # fmt: skip
            self._robot_gear = gears == "robot-rpm"
            # a window drawn by software GL can lag a real-time race by far more than a
            # headless step takes
            self.sim_timeout_s = max(self.sim_timeout_s, 10.0)
        elif server is not None:
            host, _, p = server.rpartition(":")
            if not host or not p.isdigit():
                raise ValueError(f"server must be 'host:port', not {server!r}")
            self._server = (host, int(p))
            self._robot_gear = False  # plain SCR servers treat gear 0 as neutral
        else:
            from sorl.envs.torcs.launcher import TorcsLauncher

            self._launcher = TorcsLauncher(
                track, port=port, reply_timeout_ms=reply_timeout_ms,
                max_timeouts=max_robot_timeouts, fuel=fuel, damage=damage, angles=self.angles,
                fork_server=fork_server, start_m=self.start_m,
            )  # fmt: skip
            self._robot_gear = gears == "robot-rpm"
        self.track = track
        self._client: ScrClient | None = None
        self._proc: Any = None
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
    @staticmethod
    def _windowed(
        track: str, size: tuple[int, int], camera: str, **race: Any
    ) -> dict[str, Any]:
        """The windowed race's arguments, checked now so that a bad one fails at construction."""
        from sorl.envs.torcs import render
        from sorl.envs.torcs.tracks import resolve_track

        w, h = (int(v) for v in size)
        if not (160 <= w <= 4096 and 120 <= h <= 4096):
            raise ValueError(f"render_size must be (width, height) within 160x120 ... 4096x4096, "
                             f"not {size!r}")  # fmt: skip
        render.parse_camera(camera)
        if missing := render.render_problems():
            raise render.RenderError(f"render_mode='rgb_array' needs: {'; '.join(missing)}; "
                                     f"{render.INSTALL_RENDER_HINT}")  # fmt: skip
        return {"track": resolve_track(track), "size": (w, h), "camera": camera, **race}

    @property
    def port(self) -> int:
        """The UDP port this instance talks to."""
        if self._window is not None:
            return int(self._window.port)
        if self._server is not None:
            return self._server[1]
        if self._launcher is None:
            return 0  # a windowed env before its first reset
        return int(self._launcher.port)

    @property
    def pid(self) -> int | None:
        """PID of the torcs-bin running the race (the forked race under the fork server; None
        between episodes or with an external server)."""
        if self._proc is None or not self._proc.racing():
            return None
        return int(self._proc.driver_pid)

    def _observe(self, s: dict[str, Any]) -> np.ndarray:
        raw = [s["angle"], *s["track"], s["trackPos"], s["speedX"], s["speedY"], s["speedZ"]]
        raw.extend(s["wheelSpinVel"])
        raw.append(s["rpm"])
        return (np.array(raw) * _INV_SCALE).astype(np.float32)

    def _recv(self) -> dict[str, Any]:
        """The next observation; raises ScrClosed, or _SimFailure within sim_timeout_s."""
        assert self._client is not None
        deadline = time.monotonic() + self.sim_timeout_s
        nudged = False
        while True:
            try:
                # Short waits so that a dead process is noticed quickly (poll below).
                return self._client.recv_obs(0.1)
            except ScrTimeout:
                pass
            if self._proc is not None and not self._proc.racing():
                raise _SimFailure("process_died")
            now = time.monotonic()
            if now >= deadline:
                raise _SimFailure("no_reply")
            if not nudged and now >= deadline - self.sim_timeout_s / 2:
                # Our action may have been lost (or answered a garbled observation we
                # dropped): resend it without a step number, which the robot applies to the
                # step it is waiting on.
                nudged = True
                self._client.send_action(*self._last_action, step=None, **self._action_kw())

    _ROBOT_GEAR_KW: Any = {"gear": 0, "autogear": True}  # noqa: RUF012 -- never mutated

    _FIRST_GEAR_KW: Any = {"gear": 1}  # noqa: RUF012 -- never mutated

    def _action_kw(self) -> dict[str, Any]:
        if self._robot_gear:
            return self._ROBOT_GEAR_KW
        if self.gears == "first":
            return self._FIRST_GEAR_KW
        return {"gear": python_gear(float(self._sensors.get("speedX", 0.0)))}

    def _kill(self) -> None:
        if self._client is not None:
            self.garbled += self._client.stats.garbled
            self._client.close()
            self._client = None
        if self._launcher is not None:
            self._launcher.stop()
        if self._window is not None:
            self._window.close()
            self._window = None
        self._proc = None

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a fresh race. TORCS is deterministic, so ``seed`` only seeds ``np_random``."""
        super().reset(seed=seed)
        t0 = time.perf_counter()
        if self._window_kw:
            s = self._window_first_obs()
        elif self._server is not None:
            self._restart_external()
            try:
                s = self._recv()
            except (_SimFailure, ScrClosed) as exc:
                self._kill()
                raise SimulatorError(
                    f"the SCR server {self._server[0]}:{self._server[1]} sent no first "
                    f"observation ({exc or 'closed'}); check that it is running"
                ) from exc
        else:
            s = self._launch_first_obs()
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

    def _first_obs(self, reasons: list[str], what: str) -> dict[str, Any] | None:
        """The first observation of the race just started, or None after counting and logging
        a simulator failure (its reason appended to ``reasons``; ``what`` names the race)."""
        try:
            return self._recv()
        except (_SimFailure, ScrClosed) as exc:
            reason = exc.reason if isinstance(exc, _SimFailure) else "race_ended"
            reasons.append(reason)
            self.sim_failures += 1
            output = self._proc.output(600) if self._proc is not None else ""
            log.warning(
                "TORCS %s before the first observation of %s on port %d (relaunching): %s",
                reason, what, self.port, output,
            )  # fmt: skip
            return None

    def _launch_first_obs(self) -> dict[str, Any]:
        reasons: list[str] = []
        # The fork server's next race, where it has one: the state of a fresh launch, without
        # the launch. Anything unexpected there falls back to a relaunch.
        forked = self._client is not None and self._launcher.next_race(self._client)
        if forked and (s := self._first_obs(reasons, "a forked race")) is not None:
            return s
        # A death between the handshake and the first observation is the same accident as one
        # during a step (the simulator was killed or crashed): relaunch, a bounded number of times.
        for _ in range(self.reset_attempts):
            self._kill()
            self._proc, self._client = self._launcher.launch()
            if (s := self._first_obs(reasons, "a launched race")) is not None:
                return s
            self._kill()
        raise SimulatorError(
            f"TORCS sent no first observation in {self.reset_attempts} launches "
            f"({', '.join(reasons)}); see the TORCS output logged above, or raise reset_attempts"
        )

    def _window_first_obs(self) -> dict[str, Any]:
        """A new windowed race (the last one is closed: a race that ended in a window cannot be
        restarted) and its first observation; ``reset_attempts`` tries."""
        from sorl.envs.torcs.render import RenderError, WindowedTorcs

        reasons: list[str] = []
        for _ in range(self.reset_attempts):
            self._kill()
            self._window = WindowedTorcs(**self._window_kw)
            try:
                self._window.start()
                self._proc = self._window.torcs
                self._client = ScrClient(self._window.port, angles=self.angles)
                self._client.handshake(timeout=30.0, retry_interval=1.0, alive=self._proc.alive)
                return self._recv()
            except (RenderError, ScrTimeout, ScrClosed, _SimFailure, OSError) as exc:
                reason = exc.reason if isinstance(exc, _SimFailure) else str(exc) or "closed"
                reasons.append(reason)
                self.sim_failures += 1
                self.menu_frames = list(self._window.menu_frames)
                log.warning("windowed TORCS failed to start a race (retrying): %s", reason)
        self._kill()
        raise SimulatorError(
            f"the windowed TORCS started no race in {self.reset_attempts} attempts "
            f"({'; '.join(reasons)}); run scripts/install-render.sh, or raise reset_attempts"
        )

    def render(self) -> np.ndarray | None:
        """The TORCS window now, uint8 (height, width, 3), with ``render_mode="rgb_array"``;
        None without a render mode (Gymnasium's convention)."""
        if self.render_mode is None:
            return None
        if self._window is None or self._window.x is None:
            raise RuntimeError("call reset() before render(): the window opens with the race")
        return np.asarray(self._window.x.grab(), dtype=np.uint8)

    def _restart_external(self) -> None:
        assert self._server is not None
        if self._client is not None:
            if self._client.identified:
                self._client.request_restart(timeout=2.0)
            self._client.close()
        self._client = ScrClient(self._server[1], self._server[0], angles=self.angles)
        self._client.handshake(timeout=30.0, retry_interval=1.0)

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
        except _SimFailure as exc:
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


class _SimFailure(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason
