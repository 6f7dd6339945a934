"""Reference controllers for TORCS lane keeping (used for reference returns and tests)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["pcontroller"]

# Indices in the 29-d observation of TorcsLaneKeepingEnv (see env.py).
_ANGLE, _TRACKPOS, _SPEEDX = 0, 20, 21


def pcontroller(
    sensors_or_obs: Mapping[str, object] | Sequence[float] | np.ndarray,
    target_kmh: float = 70.0,
    *,
    action_mode: str = "3d",
) -> np.ndarray:
    """A proportional lane keeper: ``steer = angle·10/π − 0.10·trackPos``, throttle holding
    ``target_kmh``.

    Accepts the raw SCR sensors (``info["sensors"]``: angle in rad, speedX in km/h) or the env's
    29-d observation (angle/π, trackPos, speedX/300). Returns ``[steer, accel, brake]``
    (``action_mode="3d"``) or ``[steer, accel − brake]`` (``"2d"``), float32.
    """
    if isinstance(sensors_or_obs, Mapping):
        angle = float(sensors_or_obs["angle"])  # type: ignore[arg-type]
        pos = float(sensors_or_obs["trackPos"])  # type: ignore[arg-type]
        speed = float(sensors_or_obs["speedX"])  # type: ignore[arg-type]
    else:
        angle = float(sensors_or_obs[_ANGLE]) * math.pi
        pos = float(sensors_or_obs[_TRACKPOS])
        speed = float(sensors_or_obs[_SPEEDX]) * 300.0
    steer = min(1.0, max(-1.0, angle * 10.0 / math.pi - 0.10 * pos))
    err = target_kmh - speed
    # Throttle proportional to the speed error around a cruising 0.5; brake only when well
    # above the target, so the controller never fights itself.
    accel = min(1.0, max(0.0, 0.5 + err / 10.0))
    brake = min(1.0, max(0.0, (-err - 5.0) / 20.0))
    if action_mode == "3d":
        return np.array([steer, accel, brake], dtype=np.float32)
    if action_mode == "2d":
        return np.array([steer, accel - brake], dtype=np.float32)
    raise ValueError(f"action_mode must be '3d' or '2d', not {action_mode!r}")
