"""Bernstein polynomial basis over a planning horizon, and evaluation of planned trajectories.

A trajectory is p(t) = sum_i c_i B_{i,n}(s), s = (t - t0) / T in [0, 1], one coefficient column per axis.
Derivatives: d^r p / dt^r = (1/T^r) * sum_i c_i dB_{i,n}^(r)(s).
"""

from __future__ import annotations

from functools import lru_cache
from math import comb

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def bernstein_basis(n: int, s: Array, deriv: int = 0) -> Array:
    """Array B[..., i] = d^deriv/ds^deriv B_{i,n}(s), shape s.shape + (n+1,); s of any shape."""
    s = np.asarray(s, dtype=np.float64)
    out = np.zeros(s.shape + (n + 1,))
    if deriv > n:
        return out
    m = n - deriv
    # r-th derivative of B_{i,n} = n!/(n-r)! * sum_j (-1)^(r-j) C(r,j) B_{i-j, n-r}
    scale = 1.0
    for q in range(deriv):
        scale *= n - q
    i = np.arange(m + 1)
    binom = np.array([comb(m, k) for k in range(m + 1)], dtype=np.float64)
    ss = s[..., None]
    low = binom * ss**i * (1.0 - ss) ** (m - i)
    for j in range(deriv + 1):
        coef = scale * (-1) ** (deriv - j) * comb(deriv, j)
        out[..., j : j + m + 1] += coef * low
    return out


@lru_cache(maxsize=32)
def sample_matrices(n: int, num_samples: int, horizon: float) -> tuple[Array, Array, Array, Array]:
    """Position, velocity, acceleration and jerk matrices (K, n+1) at K evenly spaced samples over [0, T]."""
    s = np.linspace(0.0, 1.0, num_samples)
    mats = tuple(bernstein_basis(n, s, r) / horizon**r for r in range(4))
    for m in mats:
        m.setflags(write=False)
    return mats  # type: ignore[return-value]


def initial_coefficients(n: int, horizon: float, p0: Array, v0: Array, a0: Array) -> Array:
    """The first three coefficients (3, 3) fixed by p(0), v(0), a(0): exact equality constraints."""
    c0 = p0
    c1 = c0 + v0 * horizon / n
    c2 = 2.0 * c1 - c0 + a0 * horizon**2 / (n * (n - 1))
    return np.stack([c0, c1, c2])


def evaluate(coeffs: Array, t0: float, horizon: float, t: Array | float, deriv: int = 0) -> Array:
    """Evaluate a trajectory (or its derivative) at absolute times t.

    Outside [t0, t0 + T] the trajectory holds: before t0 it is the start point, after the end it is the end
    point, and derivatives there are zero (the drone is taken to hover at the end of its plan).
    """
    t_arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
    n = coeffs.shape[0] - 1
    s_raw = (t_arr - t0) / horizon
    s = np.clip(s_raw, 0.0, 1.0)
    basis = bernstein_basis(n, s, deriv) / horizon**deriv
    out = basis @ coeffs
    if deriv > 0:
        outside = (s_raw < 0.0) | (s_raw > 1.0)
        out[outside] = 0.0
    return out
