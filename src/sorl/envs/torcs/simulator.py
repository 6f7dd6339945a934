"""The simulator behind :class:`~sorl.envs.torcs.env.TorcsLaneKeepingEnv`: a launched TORCS (a
fork server, or relaunched), a windowed one, or an external SCR server; its races' first
observations, failure detection within ``sim_timeout_s``, and clean-up.

:class:`SimulatorLink` is the env's base: the env keeps the Gymnasium API and the task (reward,
termination), this class the process and the socket, on the same instance so that a step
reaches the client without an indirection.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from sorl.envs.torcs.config import TorcsConfig
from sorl.envs.torcs.scr import ScrClient, ScrClosed, ScrTimeout
from sorl.errors import SimulatorError

__all__ = ["SimFailure", "SimulatorLink", "python_gear"]

log = logging.getLogger("sorl.envs.torcs.env")  # the env's logger, as before the split


def python_gear(speed_kmh: float) -> int:
    """DDPG-Keras-Torcs's gearbox: gear 2-6 above 50/80/110/140/170 km/h, else 1 (also used
    for SCR servers that cannot shift)."""
    gear = 1
    for top in (50.0, 80.0, 110.0, 140.0, 170.0):
        if speed_kmh > top:
            gear += 1
    return gear


class SimFailure(Exception):
    """The simulator died (``"process_died"``) or fell silent (``"no_reply"``)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class SimulatorLink:
    """The simulator side of the env (see the module docstring); not used on its own."""

    # set by the env before _connect
    gears: str
    angles: tuple[float, ...]
    sim_timeout_s: float
    reset_attempts: int
    _sensors: dict[str, Any]
    _last_action: tuple[float, float, float]
    garbled: int
    sim_failures: int

    def _connect(self, cfg: TorcsConfig) -> None:
        """Prepare the simulator ``cfg`` names; the first ``reset`` starts it."""
        self._launcher: Any = None
        self._server: tuple[str, int] | None = None
        self._window: Any = None  # the windowed race (render_mode="rgb_array")
        self._window_kw: dict[str, Any] = {}
        #: screenshots of the menus a failed windowed start passed (PIL images)
        self.menu_frames: list[Any] = []
        if cfg.render_mode is not None:
            self._window_kw = self._windowed(
                cfg.track, cfg.render_size, cfg.camera, fuel=cfg.fuel, damage=cfg.damage,
                start_m=cfg.start_m, reply_timeout_ms=cfg.reply_timeout_ms,
                max_timeouts=cfg.max_robot_timeouts,
            )  # fmt: skip
            self._robot_gear = self.gears == "robot-rpm"
            # a window drawn by software GL can lag a real-time race by far more than a
            # headless step takes
            self.sim_timeout_s = max(self.sim_timeout_s, 10.0)
        elif cfg.server is not None:
            self._server = cfg.server_address
            self._robot_gear = False  # plain SCR servers treat gear 0 as neutral
        else:
            from sorl.envs.torcs.launcher import TorcsLauncher

            self._launcher = TorcsLauncher(
                cfg.track, port=cfg.port, reply_timeout_ms=cfg.reply_timeout_ms,
                max_timeouts=cfg.max_robot_timeouts, fuel=cfg.fuel, damage=cfg.damage,
                angles=self.angles, fork_server=cfg.fork_server, start_m=cfg.start_m,
            )  # fmt: skip
            self._robot_gear = self.gears == "robot-rpm"
        self.track = cfg.track
        self._client: ScrClient | None = None
        self._proc: Any = None

    @staticmethod
    def _windowed(track: str, size: tuple[int, int], camera: str, **race: Any) -> dict[str, Any]:
        """The windowed race's arguments, checked now so that a missing tool fails at
        construction (:class:`TorcsConfig` checked ``size`` and ``camera``)."""
        from sorl.envs.torcs import render
        from sorl.envs.torcs.tracks import resolve_track

        if missing := render.render_problems():
            raise render.RenderError(f"render_mode='rgb_array' needs: {'; '.join(missing)}; "
                                     f"{render.INSTALL_RENDER_HINT}")  # fmt: skip
        return {"track": resolve_track(track), "size": size, "camera": camera, **race}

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

    def _recv(self) -> dict[str, Any]:
        """The next observation; raises ScrClosed, or SimFailure within sim_timeout_s."""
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
                raise SimFailure("process_died")
            now = time.monotonic()
            if now >= deadline:
                raise SimFailure("no_reply")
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

    def _start_race(self) -> dict[str, Any]:
        """Start a fresh race and return its first observation."""
        if self._window_kw:
            return self._window_first_obs()
        if self._server is not None:
            self._restart_external()
            try:
                return self._recv()
            except (SimFailure, ScrClosed) as exc:
                self._kill()
                raise SimulatorError(
                    f"the SCR server {self._server[0]}:{self._server[1]} sent no first "
                    f"observation ({exc or 'closed'}); check that it is running"
                ) from exc
        return self._launch_first_obs()

    def _first_obs(self, reasons: list[str], what: str) -> dict[str, Any] | None:
        """The first observation of the race just started, or None after counting and logging
        a simulator failure (its reason appended to ``reasons``; ``what`` names the race)."""
        try:
            return self._recv()
        except (SimFailure, ScrClosed) as exc:
            reason = exc.reason if isinstance(exc, SimFailure) else "race_ended"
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
            except (RenderError, ScrTimeout, ScrClosed, SimFailure, OSError) as exc:
                reason = exc.reason if isinstance(exc, SimFailure) else str(exc) or "closed"
                reasons.append(reason)
                self.sim_failures += 1
                self.menu_frames = list(self._window.menu_frames)
                log.warning("windowed TORCS failed to start a race (retrying): %s", reason)
        self._kill()
        raise SimulatorError(
            f"the windowed TORCS started no race in {self.reset_attempts} attempts "
            f"({'; '.join(reasons)}); run scripts/install-render.sh, or raise reset_attempts"
        )

    def _restart_external(self) -> None:
        assert self._server is not None
        if self._client is not None:
            if self._client.identified:
                self._client.request_restart(timeout=2.0)
            self._client.close()
        self._client = ScrClient(self._server[1], self._server[0], angles=self.angles)
        self._client.handshake(timeout=30.0, retry_interval=1.0)
