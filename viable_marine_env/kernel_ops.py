"""Elementwise math for the kernels: one source of equations, run on floats or on numpy arrays.

The single env steps one vehicle with floats (``math`` is ~20x faster than numpy on scalars); the
native vector env runs the same scalar kernels in a compiled loop over its N vehicles
(:mod:`viable_marine_env._batch`); the filter's reference paths and the reachability tools run them on
numpy arrays. All call kernels built by the ``make_*`` factories of :mod:`dynamics`, :mod:`thrusters`,
:mod:`autopilot`, :mod:`viability` and :mod:`task` with one of the namespaces below, so the physics is
written once. Each factory passes what it builds through ``ops.jit``: the identity, or ``numba.njit``
for the compiled scalar namespace (numba is a dependency; ``VIABLE_MARINE_JIT=0`` runs the same code as
plain Python).
"""

from __future__ import annotations

import math
import os
from functools import lru_cache
from types import SimpleNamespace

import numpy as np


def _clip_scalar(value: float, low: float, high: float) -> float:
    return low if value < low else (high if value > high else value)


def _clip_array(value: np.ndarray, low: float, high: float) -> np.ndarray:
    return np.minimum(np.maximum(value, low), high)


_TWO_PI = 2.0 * math.pi


def _sincos_scalar(angle: float) -> tuple[float, float]:
    return math.sin(angle), math.cos(angle)


def _sincos_array(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # numpy's float64 sin and cos cost ~3x its tan here; the half-angle form needs one tan and is
    # exact to a few ulps (t = tan(angle/2) is large only near +-pi, where the forms stay accurate)
    t = np.tan(0.5 * angle)
    t2 = t * t
    inv = 1.0 / (1.0 + t2)
    return 2.0 * t * inv, (1.0 - t2) * inv


#: below this magnitude the Taylor series of :func:`_turn_scalar` is exact to rounding
_SMALL_ANGLE = 0.1
_SIN_TAYLOR = tuple((-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 6))  # x**3 ... x**11
_COS_TAYLOR = tuple((-1.0) ** k / math.factorial(2 * k) for k in range(1, 6))  # x**2 ... x**10


def _turn_scalar(sin: float, cos: float, angle: float) -> tuple[float, float]:
    """``sin, cos`` of a heading turned by ``angle`` (the angle addition formulas). The integrator turns the
    heading by ``h r / 2`` per stage (a few mrad): there a short series gives the angle's sine and cosine,
    several times cheaper than libm's; for ``|angle| <= 0.1`` its first omitted terms (x**13 / 13!,
    x**12 / 12!) are below 3e-21, far under the rounding of the result."""
    if abs(angle) <= _SMALL_ANGLE:
        s1, s2, s3, s4, s5 = _SIN_TAYLOR
        c1, c2, c3, c4, c5 = _COS_TAYLOR
        a2 = angle * angle
        sin_a = angle + angle * a2 * (s1 + a2 * (s2 + a2 * (s3 + a2 * (s4 + a2 * s5))))
        cos_a = 1.0 + a2 * (c1 + a2 * (c2 + a2 * (c3 + a2 * (c4 + a2 * c5))))
    else:
        sin_a, cos_a = math.sin(angle), math.cos(angle)
    return sin * cos_a + cos * sin_a, cos * cos_a - sin * sin_a


def _turn_array(sin: np.ndarray, cos: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sin_a, cos_a = _sincos_array(angle)
    return sin * cos_a + cos * sin_a, cos * cos_a - sin * sin_a


def _wrap_scalar(angle: float) -> float:
    if -math.pi < angle <= math.pi:  # the common case, where the formula gives the angle itself
        return angle
    return angle + _TWO_PI * math.floor((math.pi - angle) / _TWO_PI)


def _wrap_array(angle: np.ndarray) -> np.ndarray:
    # to (-pi, pi]; floor is ~20x cheaper than np.mod on this kind of machine
    return angle + _TWO_PI * np.floor((np.pi - angle) / _TWO_PI)


def _hypot_scalar(a: float, b: float) -> float:
    # the lengths here are metres and metres per second: no overflow to guard against, and libm's hypot
    # costs several times the square root
    return math.sqrt(a * a + b * b)


def _select_scalar(condition: bool, if_true: float, if_false: float) -> float:
    return if_true if condition else if_false


def _no_jit(function):
    return function


SCALAR = SimpleNamespace(sin=math.sin, cos=math.cos, tan=math.tan, sincos=_sincos_scalar, turn=_turn_scalar,
                         clip=_clip_scalar, wrap=_wrap_scalar, maximum=max, atan2=math.atan2, hypot=_hypot_scalar,
                         select=_select_scalar, jit=_no_jit, name="scalar")
ARRAY = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, sincos=_sincos_array, turn=_turn_array,
                        clip=_clip_array, wrap=_wrap_array, maximum=np.maximum, atan2=np.arctan2, hypot=np.hypot,
                        select=np.where, jit=_no_jit, name="array")


@lru_cache(maxsize=1)
def compiled_scalar_ops() -> SimpleNamespace | None:
    """The scalar namespace compiled by numba, or None without numba (or with ``VIABLE_MARINE_JIT=0``).

    Set the environment variable ``VIABLE_MARINE_JIT=0`` to use the pure-Python scalar path.
    """
    if os.environ.get("VIABLE_MARINE_JIT", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None
    jit = numba.njit(cache=False)
    return SimpleNamespace(sin=math.sin, cos=math.cos, tan=math.tan, sincos=jit(_sincos_scalar),
                           turn=jit(_turn_scalar), clip=jit(_clip_scalar), wrap=jit(_wrap_scalar), maximum=max,
                           atan2=math.atan2, hypot=jit(_hypot_scalar), select=jit(_select_scalar), jit=jit,
                           name="numba")


def best_scalar_ops() -> SimpleNamespace:
    """Compiled scalar math when numba is installed, else pure Python (same equations, same results)."""
    return compiled_scalar_ops() or SCALAR


def named_ops(name: str) -> SimpleNamespace:
    """The namespace of that ``name``: ``"scalar"``, ``"array"`` or ``"numba"`` (the compiled one)."""
    if name == "numba" and compiled_scalar_ops() is not None:
        return compiled_scalar_ops()
    named = {"scalar": SCALAR, "array": ARRAY}
    if name not in named:
        raise ValueError(f"name={name!r} is not known: choose 'scalar', 'array' or 'numba' (with numba installed)")
    return named[name]
