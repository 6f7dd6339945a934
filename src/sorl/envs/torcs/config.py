"""``TorcsConfig``: every setting of :class:`~sorl.envs.torcs.env.TorcsLaneKeepingEnv`, checked
in one place, and the named presets ``"sorl"`` (the defaults) and ``"lineage"``. Building one
starts nothing: experiment code can check a setting without an env.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from sorl.envs.torcs.scr import DEFAULT_ANGLES, resolve_angles

__all__ = [
    "GEARS",
    "LINEAGE",
    "PRESETS",
    "REWARDS",
    "TERMINATIONS",
    "TorcsConfig",
]

REWARDS = ("paper-a", "paper-b", "ddpg")
TERMINATIONS = ("off_track", "stuck", "collision", "backwards", "race_ended")
#: Who shifts: ``robot-rpm`` sorl's robot by engine speed; ``lineage-speed`` by speed as
#: DDPG-Keras-Torcs does (:func:`~sorl.envs.torcs.env.python_gear`); ``first`` gear 1 throughout
#: (gym_torcs).
GEARS = ("robot-rpm", "lineage-speed", "first")

#: The paper's code lineage's TORCS setting, option by option (docs/survival.md, deviations
#: table; ``experiments/recipes/torcs-lineage-env.toml`` sets the same). A plain dict of
#: keyword arguments, so that ``gym.make(ENV_ID, **LINEAGE)`` and ``env_kwargs`` take it as is.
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

#: Named settings, as overrides of the defaults: ``"sorl"`` is sorl's earlier setting (the
#: defaults, under which every committed run was trained), ``"lineage"`` is :data:`LINEAGE`.
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {"sorl": MappingProxyType({}), "lineage": MappingProxyType(LINEAGE)}
)


@dataclasses.dataclass(frozen=True, kw_only=True, slots=True)
class TorcsConfig:
    """The settings of one TORCS lane-keeping env; a bad value raises ``ValueError`` here.

    The defaults are the ``"sorl"`` preset. Numbers the env uses as such are stored converted
    (``start_m=100`` holds ``100.0``), angle lists as tuples; names stay names (``angles=
    "lineage"``, ``gears=None``: see :attr:`ray_angles` and :attr:`gear_rule`).
    """

    # -- the race ---------------------------------------------------------------------------
    #: ``category/name`` or bare name of an installed track.
    track: str = "road/g-track-1"
    #: how far before the start line the car starts, m (the lineage: 100).
    start_m: float = 25.0
    #: keep TORCS's fuel consumption on.
    fuel: bool = False
    #: keep TORCS's damage on (the lineage: on).
    damage: bool = False
    #: the 19 range-finder angles (degrees) sent in the handshake, or a name: ``"scr"`` (-90 ...
    #: 90, the default) or ``"lineage"`` (-45 ... 45, dense ahead).
    angles: str | tuple[float, ...] = DEFAULT_ANGLES

    # -- actions and reward -----------------------------------------------------------------
    #: ``"paper-a"``, ``"paper-b"`` or ``"ddpg"`` (:data:`REWARDS`).
    reward: str = "paper-a"
    #: ``"3d"`` ``[steer, accel, brake]`` or ``"2d"`` ``[steer, accel−brake]``.
    action_mode: str = "3d"
    #: let the robot shift gears (else the env shifts by speed); ``gears`` wins.
    autogear: bool = True
    #: ``"robot-rpm"``, ``"lineage-speed"`` or ``"first"`` (:data:`GEARS`; None: from
    #: ``autogear``).
    gears: str | None = None
    #: the step's reward when the damage grew (the lineage: -1; None: the reward as computed).
    damage_reward: float | None = None
    #: the reward of the step that left the track (the lineage: -200; None: as computed).
    off_track_reward: float | None = None

    # -- episode end ------------------------------------------------------------------------
    #: the max-allowed step n_max (None: no limit of the env's own).
    max_episode_steps: int | None = 3000
    #: ``"trackpos"`` (|trackPos| > 1) or ``"lineage"`` (or a range finder < 0).
    off_track: str = "trackpos"
    #: ``"sorl"`` (``stuck_steps`` slow steps) or ``"lineage"`` (one step of low progress);
    #: both after ``stuck_grace_steps``.
    stuck: str = "sorl"
    stuck_speed_kmh: float = 5.0
    stuck_steps: int = 100
    stuck_grace_steps: int = 100
    #: ``"sorl"`` (``backwards_steps`` steps moving backwards) or ``"lineage"`` (one step
    #: facing backwards, at any speed).
    backwards: str = "sorl"
    backwards_steps: int = 10

    # -- the simulator ----------------------------------------------------------------------
    #: the robot's UDP port (None: a free one per instance).
    port: int | None = None
    #: ``"host:port"`` of an already running SCR server instead of launching TORCS; ``reset``
    #: then asks it to restart the race (``meta 1``).
    server: str | None = None
    #: how long the robot waits for each action before applying the last one.
    reply_timeout_ms: int = 10000
    #: unanswered observations in a row after which the robot ends the race (0: never).
    max_robot_timeouts: int = 3
    #: silence after which the simulator counts as hung, s.
    sim_timeout_s: float = 1.0
    #: launches ``reset`` tries when the simulator dies or hangs before its first observation.
    reset_attempts: int = 3
    #: start each race after the first from a fork of the launched TORCS instead of a relaunch.
    fork_server: bool = True
    #: put the raw sensors in ``info["sensors"]`` at every step.
    info_sensors: bool = True

    # -- rendering --------------------------------------------------------------------------
    #: None (headless) or ``"rgb_array"``: race in a TORCS window under Xvfb.
    render_mode: str | None = None
    #: ``(width, height)`` of that window.
    render_size: tuple[int, int] = (640, 480)
    #: its camera (:data:`sorl.envs.torcs.render.CAMERAS` or ``"LIST/INDEX"``).
    camera: str = "behind"

    def __post_init__(self) -> None:
        # The checks run in the order the env's constructor ran them, so that a setting with
        # several bad values reports the same one first.
        if self.render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', not {self.render_mode!r}")
        if self.render_mode is not None and self.server is not None:
            raise ValueError(
                "render_mode='rgb_array' races in a TORCS window of its own; it "
                "cannot render an external server (drop server= or render_mode=)"
            )
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, not {self.reward!r}")
        if self.action_mode not in ("3d", "2d"):
            raise ValueError(f"action_mode must be '3d' or '2d', not {self.action_mode!r}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError("max_episode_steps must be positive or None")
        if self.sim_timeout_s <= 0:
            raise ValueError("sim_timeout_s must be positive")
        if self.reset_attempts < 1:
            raise ValueError("reset_attempts must be >= 1")
        for name, value, allowed in (
            ("gears", self.gear_rule, GEARS),
            ("off_track", self.off_track, ("trackpos", "lineage")),
            ("stuck", self.stuck, ("sorl", "lineage")),
            ("backwards", self.backwards, ("sorl", "lineage")),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, not {value!r}")
        start_m = self.start_m
        if not (math.isfinite(float(start_m)) and float(start_m) >= 0):
            raise ValueError(f"start_m must be a distance >= 0 in metres, not {start_m!r}")
        for name in ("damage_reward", "off_track_reward"):
            r = getattr(self, name)
            if r is not None and not math.isfinite(float(r)):
                raise ValueError(f"{name} must be a finite number or None, not {r!r}")
        self._normalise(resolve_angles(self.angles))
        if self.render_mode is not None:
            self._check_window()
        elif self.server is not None:
            self._server_address()
        if isinstance(self.render_size, list):  # from TOML or JSON: keep the config hashable
            object.__setattr__(self, "render_size", tuple(self.render_size))

    def _check_window(self) -> None:
        from sorl.envs.torcs import render

        size = self.render_size
        w, h = (int(v) for v in size)
        if not (160 <= w <= 4096 and 120 <= h <= 4096):
            raise ValueError(f"render_size must be (width, height) within 160x120 ... 4096x4096, "
                             f"not {size!r}")  # fmt: skip
        render.parse_camera(self.camera)
        object.__setattr__(self, "render_size", (w, h))

    def _normalise(self, angles: tuple[float, ...]) -> None:
        # the conversions the env always made, in its order, so that its attributes keep their
        # types and a value that cannot be converted fails as it did
        put = object.__setattr__
        put(self, "start_m", float(self.start_m))
        for name in ("damage_reward", "off_track_reward"):
            if (r := getattr(self, name)) is not None:
                put(self, name, float(r))
        put(self, "reset_attempts", int(self.reset_attempts))
        put(self, "stuck_speed_kmh", float(self.stuck_speed_kmh))
        for name in ("stuck_steps", "stuck_grace_steps", "backwards_steps"):
            put(self, name, int(getattr(self, name)))
        put(self, "sim_timeout_s", float(self.sim_timeout_s))
        if not isinstance(self.angles, str):
            put(self, "angles", angles)
        put(self, "info_sensors", bool(self.info_sensors))
        self.reply_timeout_s  # noqa: B018 -- a non-number fails here

    def _server_address(self) -> tuple[str, int]:
        assert self.server is not None
        host, _, p = self.server.rpartition(":")
        if not host or not p.isdigit():
            raise ValueError(f"server must be 'host:port', not {self.server!r}")
        return host, int(p)

    # -- derived settings -------------------------------------------------------------------
    @property
    def gear_rule(self) -> str:
        """Who shifts (:data:`GEARS`): ``gears``, or what ``autogear`` implies when it is None."""
        if self.gears is not None:
            return self.gears
        return "robot-rpm" if self.autogear else "lineage-speed"

    @property
    def ray_angles(self) -> tuple[float, ...]:
        """The 19 range-finder angles in degrees, ``angles`` resolved."""
        return tuple(resolve_angles(self.angles))

    @property
    def reply_timeout_s(self) -> float:
        """``reply_timeout_ms`` in seconds."""
        return self.reply_timeout_ms / 1000.0

    @property
    def server_address(self) -> tuple[str, int] | None:
        """``(host, port)`` of ``server``, or None when the env launches TORCS itself."""
        return None if self.server is None else self._server_address()

    # -- building ---------------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TorcsConfig:
        """The setting :data:`PRESETS` names (``"sorl"`` or ``"lineage"``), with ``overrides``."""
        if name not in PRESETS:
            raise ValueError(f"preset must be one of {tuple(PRESETS)}, not {name!r}")
        return cls().replace(**{**PRESETS[name], **overrides})

    def replace(self, **changes: Any) -> TorcsConfig:
        """A copy with ``changes``, checked again; an unknown name raises ``TypeError`` naming
        the valid ones."""
        if unknown := [k for k in changes if k not in _FIELDS]:
            close = [m for k in unknown for m in difflib.get_close_matches(k, _FIELDS, 1)]
            hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
            raise TypeError(
                f"unknown TORCS env setting{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(map(repr, unknown))}{hint}; valid: {', '.join(_FIELDS)}"
            )
        return dataclasses.replace(self, **changes) if changes else self

    def overrides(self) -> dict[str, Any]:
        """The settings that differ from the defaults, as keyword arguments (``env_kwargs``):
        ``TorcsConfig.preset("lineage").overrides() == LINEAGE``."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != f.default
        }


_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(TorcsConfig))
