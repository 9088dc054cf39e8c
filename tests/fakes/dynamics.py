"""The point-mass dynamics both fake vehicles fly: a second-order setpoint follower, as a flight controller's
position loop looks from outside -- ``a = a_ff + kp (p_sp - p) + kd (v_sp - v)``, its norm clipped to
``A_MAX``, integrated (semi-implicit Euler) at ``SIM_HZ`` -- and a floor at height 0.

Frame-agnostic: the fake Crazyflie calls it in ENU (z up), the fake MAVLink vehicle in NED (z down); the floor
takes the sign of "up" along z.
"""

from __future__ import annotations

import numpy as np

SIM_HZ = 200.0
KP, KD, A_MAX = 25.0, 10.0, 12.0


def follow_setpoint(
    p: np.ndarray, v: np.ndarray, p_sp: np.ndarray, v_sp: np.ndarray, a_sp: np.ndarray, h: float
) -> None:
    """One step of ``h`` s towards the setpoint (position, velocity, feed-forward acceleration); ``p`` and
    ``v`` are updated in place."""
    a = a_sp + KP * (p_sp - p) + KD * (v_sp - v)
    n = float(np.linalg.norm(a))
    if n > A_MAX:
        a *= A_MAX / n
    v += h * a
    p += h * v


def stop_at_floor(p: np.ndarray, v: np.ndarray, up: float = 1.0) -> bool:
    """Keep the vehicle on or above the floor (height ``up * p[2]`` >= 0, ``up`` = +1 for ENU, -1 for NED):
    a vehicle below it is put on it and loses its downward velocity. True if it was below."""
    if up * p[2] >= 0.0:
        return False
    p[2] = 0.0
    v[2] = up * max(up * v[2], 0.0)
    return True
