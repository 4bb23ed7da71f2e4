"""One way to put a filter in front of an env: filters by name.

``make_filter("qp", env)`` builds the filter for a ``ViableMarine-v0`` env (single or native vector env),
robust to what the env declares (current bound, model uncertainty, measurement error);
``wrap_with_filter(env, "qp")`` returns the env behind it (``"none"``: the env itself). The names:

==========================  ====================================================================
``"qp"``                    :class:`~safety_filter.QPSafetyFilter` from the env's declarations
``"switching"``             the paper's switching law (26)/(33), :class:`~safety_filter.SwitchingFilter`
``"none"``                  no filter
``"qp-nominal"``            the QP filter that ignores model and measurement error (the ablation of
                            the robust rows: the filter of an exact model read from an exact state)
``"qp-no-lag"``             the paper's first-order rows (21) on the command
``"qp-no-margin"``          no sampled-data tightening
``"qp-constant-margin"``    the constant part of the sampled-data tightening only
==========================  ====================================================================
"""

from __future__ import annotations

from typing import Any, Callable

from .filters import QPSafetyFilter, SwitchingFilter
from .wrappers import SafetyFilterWrapper, VectorSafetyFilterWrapper

__all__ = ["FILTERS", "make_filter", "wrap_with_filter"]

FILTERS: dict[str, Callable[..., Any] | None] = {
    "qp": lambda env, **kw: QPSafetyFilter.from_env(env, **kw),
    "switching": lambda env, **kw: SwitchingFilter.from_env(env, **kw),
    "none": None,
    "qp-nominal": lambda env, **kw: QPSafetyFilter.from_env(
        env, **{"model_uncertainty": None, "measurement_error": None, "tracking_error": (0.0, 0.0), **kw}),
    "qp-no-lag": lambda env, **kw: QPSafetyFilter.from_env(env, **{"lag": False, **kw}),
    "qp-no-margin": lambda env, **kw: QPSafetyFilter.from_env(
        env, **{"sampled_data_margin": 0.0, "sampled_data_scale": 0.0, **kw}),
    "qp-constant-margin": lambda env, **kw: QPSafetyFilter.from_env(env, **{"sampled_data_scale": 0.0, **kw}),
}


def make_filter(name: str, env, **overrides: Any):
    """The filter called ``name`` for ``env`` (None for ``"none"``).

    :param name: one of :data:`FILTERS`
    :param env: the env the filter reads its parameters from (a ``ViableMarine-v0`` env or vector env)
    :param overrides: keyword arguments of the filter's ``from_env``
    """
    if name not in FILTERS:
        raise ValueError(f"filter={name!r} is not known: choose one of {sorted(FILTERS)}")
    build = FILTERS[name]
    if build is None:
        if overrides:
            raise ValueError(f"filter='none' takes no arguments, got {sorted(overrides)}")
        return None
    return build(env, **overrides)


def wrap_with_filter(env, name: str, declared_env=None, correction_penalty: float = 0.0, **overrides: Any):
    """``env`` behind the filter called ``name`` (``"none"``: ``env`` itself).

    :param env: a ``ViableMarine-v0`` env or its native vector env
    :param declared_env: the env whose declarations the filter is built from (default: ``env``): e.g. a
        campaign that simulates one plant while the filter is told the whole uncertainty set
    :param correction_penalty: see :class:`~safety_filter.SafetyFilterWrapper`
    """
    flt = make_filter(name, env if declared_env is None else declared_env, **overrides)
    if flt is None:
        return env
    vector = hasattr(env, "num_envs") and hasattr(env.unwrapped, "autoreset_envs")
    wrapper = VectorSafetyFilterWrapper if vector else SafetyFilterWrapper
    return wrapper(env, flt, correction_penalty=correction_penalty)
