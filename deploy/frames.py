"""Frames and units at the hardware boundary -- every conversion in one place, each one tested.

The swarm frame (every topic, every planner input): right-handed ENU, z up, metres, seconds; yaw in radians,
counter-clockwise from +x. A vehicle's own local frame is converted *here*, at the bridge, and nowhere else.

* MAVLink ``LOCAL_POSITION_NED`` / ``SET_POSITION_TARGET_LOCAL_NED`` (``MAV_FRAME_LOCAL_NED``): x north,
  y east, z down. ENU -> NED swaps x and y and negates z (the map is its own inverse); yaw_ned =
  pi/2 - yaw_enu (clockwise from north).
* Crazyflie world frame (Lighthouse / mocap / flow deck): right-handed, z up -- the same axes as the swarm,
  so only the fleet's frame offset applies. cflib units differ per call (checked against cflib 0.1.34):
  ``HighLevelCommander.go_to/takeoff/land`` take yaw in **radians**; ``Commander.send_position_setpoint``
  takes yaw in **degrees**; ``Commander.send_full_state_setpoint`` packs position, velocity and acceleration
  as ``int(value * 1000)`` into **int16** (mm, mm/s, mm/s^2), so |value| must stay below 32.767 or
  ``struct.pack`` raises.

Frame offset (fleet file): the position of the vehicle's local origin in the swarm frame, so
``p_swarm = p_local_enu + offset`` and ``p_local_enu = p_swarm - offset``. Velocities and accelerations are
not offset.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

INT16_LIMIT_M = 32.767  # the largest |value| cflib's full-state setpoint packs into int16 mm
G = 9.81


class UnitError(ValueError):
    """A value that the vehicle's protocol cannot carry (out of range, non-finite)."""


def _vec(x: object) -> Array:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise UnitError(f"expected a finite 3-vector (got {x!r})")
    return a


def enu_to_ned(v: object) -> Array:
    """ENU (x east, y north, z up) -> NED (x north, y east, z down). Its own inverse."""
    e = _vec(v)
    return np.array([e[1], e[0], -e[2]])


def ned_to_enu(v: object) -> Array:
    """NED -> ENU (the same swap-and-negate)."""
    return enu_to_ned(v)


def yaw_enu_to_ned(yaw: float) -> float:
    """Yaw CCW from east (ENU) -> yaw CW from north (NED), wrapped to (-pi, pi]."""
    return wrap_pi(math.pi / 2 - float(yaw))


def yaw_ned_to_enu(yaw: float) -> float:
    return wrap_pi(math.pi / 2 - float(yaw))


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.remainder(float(a), 2 * math.pi)
    return math.pi if w == -math.pi else w


def swarm_to_local(p: object, offset: object) -> Array:
    """A swarm-frame position -> the vehicle's local (z-up) frame: subtract the frame offset."""
    return _vec(p) - _vec(offset)


def local_to_swarm(p: object, offset: object) -> Array:
    return _vec(p) + _vec(offset)


def check_int16_mm(name: str, v: object) -> Array:
    """A 3-vector in metres (or m/s, m/s^2) that cflib's full-state setpoint can pack as int16 mm."""
    a = _vec(v)
    if np.any(np.abs(a) >= INT16_LIMIT_M):
        raise UnitError(f"{name} {a.tolist()} exceeds the full-state setpoint's int16 mm range (±32.767)")
    return a


def rad_to_deg(a: float) -> float:
    return math.degrees(float(a))
