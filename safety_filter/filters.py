"""Safety filters: any commanded (u_r, r) in, a viable command out, with a fixed diagnostics dict.

- :class:`QPSafetyFilter`: the projection onto the regulation map (docs/filter.md): the closest command,
  in the weighted norm, that meets every row of a :class:`~safety_filter.model.ConstraintModel`.
- :class:`SwitchingFilter`: the paper's switching law (26)/(33) applied to any command, the baseline.

Both take one state ``(6,)`` and command ``(2,)`` in physical units, or a batch ``(N, 6)``, ``(N, 2)``,
in the same call. A filter never passes an unsafe command through and never raises in an episode:
an infeasible problem, a solver failure or a NaN/infinite command gets the documented backup, and
``info["status"]`` says so.

The diagnostics (``info``), the same keys for every call:

==================  ==========================================================================
``u_nom``           the command as given (NaN kept)
``u_applied``       the filtered command
``intervened``      the filter changed the command, or decided it by its backup (the least-violating
                    command may be the command itself)
``status``          ``"inactive"`` (command kept), ``"active"`` (projected), ``"backup"``: the labels of
                    :class:`~safety_filter.qp.FilterStatus`
``backup``          the backup law was used (infeasible rows, solver failure, invalid command)
``backup_reason``   why: ``"infeasible"`` (no command in the box meets every row), ``"solver"`` (the
                    solver failed, or its answer broke a row or the box), ``"invalid_command"``; ``""``
``invalid_command`` the command had NaN or inf entries
``active_rows``     rows active at the solution (J constraints; the box is not included)
``constraints``     the constraint values c_j (<= 0 is safe)
``barrier``         the barrier values h_j the rows keep <= 0 (= c_j for plain rows)
``margins``         row slack ``b - A w`` at the applied command (< 0: that row is not met)
``correction``      weighted norm of ``u_applied - u_nom`` (0 for an invalid command)
``violation``       least violation of the rows when infeasible (normalised units), else 0
==================  ==========================================================================
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from .paper_laws import switching_law, viable_command
from viable_marine_env.params import SensorParams, TaskParams
from viable_marine_env.viability import viability_constraints

from .model import ConstraintModel, MarineConstraintModel, Rows
from .qp import (ACTIVE, FEAS_TOL, INACTIVE, INFEASIBLE, MODE_CHECKED, MODE_DIAGNOSE, MODE_FILTER, OSQP_TIGHT,
                 REASON_INVALID, _NONE_B, _NONE_F, FilterStatus, _triples, check_solver_options, decide,
                 decide_with_scratch, decide_work_size, least_violation, meets_rows, pack_parameters, solve_qpsolvers)

__all__ = ["QPSafetyFilter", "SwitchingFilter", "STATUS_NAMES", "FilterStatus"]

STATUS_NAMES = np.array([status.label for status in FilterStatus])
_BACKUP = FilterStatus.BACKUP
_MARINE_STATE = "[x, y, psi, u_r, v_r, r]"
_F64, _BOOL, _ND = np.dtype(np.float64), np.dtype(np.bool_), np.ndarray
_STATUS_SCALARS = tuple(STATUS_NAMES)  # numpy str scalars, as indexing the labels gives on the batch path


def _batch(state, command, state_dim: int | None = 6, check_finite: bool = True):
    s = np.asarray(state, dtype=float)
    w = np.asarray(command, dtype=float)
    single = s.ndim == 1
    s2, w2 = np.atleast_2d(s), np.atleast_2d(w)
    if s2.ndim != 2 or w2.ndim != 2 or w2.shape[1] != 2 or len(s2) != len(w2):
        raise ValueError(f"state and command must have shapes (n,) and (2,), or (N, n) and (N, 2); "
                         f"got {s.shape} and {w.shape}")
    if state_dim is not None and s2.shape[1] != state_dim:  # a compiled row kernel would read past each row
        names = f" {_MARINE_STATE}" if state_dim == 6 else ""
        raise ValueError(f"state must have {state_dim} entries{names} per row, got shape {s.shape}")
    if check_finite and not np.isfinite(s2).all():  # else the compiled call checks it
        raise ValueError("state must be finite (the filter needs the true state)")
    return s2, w2, single


def _unbatch(w, info, single):
    if not single:
        return w, info
    return w[0], {k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in info.items()}


class QPSafetyFilter:
    """Projection of any command onto the viable controls (the regulation map R_K, docs/filter.md).

    ``min (w - w_cmd)^T W (w - w_cmd)`` s.t. the model's rows ``A w <= b`` and the command bounds.

    :param model: the constraint model (rows and bounds)
    :param solver: ``"exact"`` (the closed-form active-set solve, exact for two variables) or a
        ``qpsolvers`` backend name (``"osqp"``, ``"daqp"``, ``"quadprog"``, ``"clarabel"``, ...)
    :param weights: diagonal of W; default ``(1/u_max^2, 1/r_max^2)`` (the correction in normalised units)
    :param backup: ``"relaxed"`` (default: the least-violation solve, then the command closest to
        ``w_cmd`` among the least-violating ones) or ``"viable_law"`` (the paper's viable law of the
        most critical constraint)
    :param solver_options: passed to ``qpsolvers.solve_qp`` (e.g. OSQP's ``eps_abs``)
    """

    def __init__(self, model: ConstraintModel, solver: str = "exact", weights=None, backup: str = "relaxed",
                 **solver_options: Any):
        if not isinstance(model, ConstraintModel):
            raise ValueError(f"model={model!r} is not a ConstraintModel (rows(), row_names, command bounds)")
        if solver != "exact":
            import qpsolvers

            if solver not in qpsolvers.available_solvers:
                raise ValueError(f"solver={solver!r} is not available: use 'exact' or one of "
                                 f"{sorted(qpsolvers.available_solvers)}")
        if backup not in ("relaxed", "viable_law"):
            raise ValueError(f"backup={backup!r} is not known: choose 'relaxed' or 'viable_law'")
        if backup == "viable_law" and not hasattr(model, "backup_command"):
            raise ValueError("backup='viable_law' needs a model with backup_command(states, rows)")
        self.model = model
        self.solver = solver
        self.backup = backup
        span = np.asarray(model.command_high, dtype=float)
        self.weights = 1.0 / span ** 2 if weights is None else np.asarray(weights, dtype=float)
        if self.weights.shape != (2,) or not np.all(np.isfinite(self.weights) & (self.weights > 0)):
            raise ValueError(f"weights={weights!r} is not allowed: two finite numbers > 0")
        if solver == "exact" and solver_options:
            raise ValueError(f"solver options {solver_options!r} are not allowed with solver='exact' (it takes "
                             "none): pass them with a qpsolvers backend")
        if solver == "osqp":  # the user's options over the tight defaults (OSQP's own break the rows)
            solver_options = {**OSQP_TIGHT, **solver_options}
        if solver != "exact":
            check_solver_options(solver, **solver_options)  # a refused option raises here, not in every call
        self.solver_options = solver_options
        self._state_dim = getattr(model, "state_dim", 6 if isinstance(model, MarineConstraintModel) else None)
        # the single-state fast path: the exact solver on compiled rows of the marine state (see _filter_one)
        self._single_ok = solver == "exact" and self._state_dim == 6 and hasattr(model, "compiled_rows")
        self._one = None  # its kernel and scratch, built at the first call (see _single_kernel)

    @classmethod
    def from_env(cls, env, solver: str = "exact", *, gamma: float = 1.0, weights=None, current="auto",
                 delta_max: float | None = None, sampled_data_margin: float | None = None,
                 sampled_data_scale: float | None = None, lag: bool = True,
                 lag_time_constant: float | None = None, include_domain: bool = True, backup: str = "relaxed",
                 model_uncertainty="auto", measurement_error="auto", tracking_error="auto",
                 domain_margin: float | None = None, measurement_tightening: str = "barrier",
                 **solver_options: Any) -> "QPSafetyFilter":
        """The filter for a ``ViableMarine-v0`` env (or its vector env), from its parameters.

        :param current: ``"auto"`` (still water if the env has no current, else the robust form with
            the env's ``delta_max``: the filter is not told the current), ``None``, ``"robust"`` or a
            known ``(V_c, beta_c)``
        :param sampled_data_margin: tightening of the rows for the held command; None: the default
            of :func:`default_sampled_data_margin` for the env's control period
        :param sampled_data_scale: tightening proportional to each row's norm (see
            :class:`~safety_filter.model.MarineConstraintModel`); None: the default of
            :func:`default_sampled_data_margin`
        :param lag: write the rows on the autopilot's first-order tracking (a second-order CBF);
            ``False``: the plain first-order rows on the command, as in the paper
        :param model_uncertainty: ``"auto"`` (the env's declared
            :class:`~viable_marine_env.ModelUncertainty`), None (none) or a ``ModelUncertainty``
        :param measurement_error: ``"auto"`` (the env's declared
            :class:`~viable_marine_env.MeasurementError`), None (exact state) or a ``MeasurementError``
        :param tracking_error: ``"auto"`` (the bound of the env's robust autopilot over the declared sets,
            :meth:`~viable_marine_env.env.EnvConfig.tracking_error_bound`), or ``(E_u, E_r)``
        :param domain_margin: how far the rows keep the true heading from the domain edge [rad]; None:
            twice the heading error + 0.01 (see :class:`~safety_filter.model.MarineConstraintModel`)

        The filter is robust to what the env *declares*: the current bound, the model uncertainty and the
        measurement error; feed it the estimate (``env.unwrapped.state_estimate``, as the wrappers do).
        """
        cfg = env.unwrapped.config
        if cfg.action_type != "velocity":
            raise ValueError("the safety filter filters commanded velocities: use action_type='velocity'")
        if current == "auto":
            current = None if cfg.current.delta_max == 0.0 else "robust"
        if delta_max is None:
            delta_max = cfg.delta_max
        if model_uncertainty == "auto":
            model_uncertainty = cfg.model_uncertainty
        if measurement_error == "auto":
            measurement_error = cfg.measurement_error
        if isinstance(tracking_error, str):
            if tracking_error != "auto":
                raise ValueError(f"tracking_error={tracking_error!r} is not known: use 'auto' or (E_u, E_r)")
            tracking_error = cfg.tracking_error_bound() if cfg.autopilot == "robust" and lag else (0.0, 0.0)
            if cfg.autopilot != "robust" and not (cfg.model_uncertainty.is_zero and cfg.measurement_error.is_zero):
                raise ValueError("a filter robust to model or measurement error needs the env's robust autopilot "
                                 "(autopilot='robust'), whose tracking-error bound it uses")
        default_margin, default_scale = default_sampled_data_margin(cfg.dt)
        sampled_data_margin = default_margin if sampled_data_margin is None else sampled_data_margin
        sampled_data_scale = default_scale if sampled_data_scale is None else sampled_data_scale
        model = MarineConstraintModel(
            cfg.vehicle, cfg.sensor, u_max=cfg.u_max, r_max=cfg.r_max, gamma=gamma, k_u=cfg.k_u, k_r=cfg.k_r,
            lag_time_constant=(lag_time_constant if lag else 0.0), current=current, delta_max=delta_max,
            sampled_data_margin=sampled_data_margin, sampled_data_scale=sampled_data_scale,
            include_domain=include_domain, task=cfg.task, model_uncertainty=model_uncertainty,
            measurement_error=measurement_error, tracking_error=tracking_error, domain_margin=domain_margin,
            measurement_tightening=measurement_tightening)
        return cls(model, solver=solver, weights=weights, backup=backup, **solver_options)

    def filter(self, state, command) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter one command ``(2,)`` at one state ``(6,)``, or a batch ``(N, 2)`` at ``(N, 6)``.

        :return: the viable command (same shape as ``command``) and the diagnostics
        """
        # one float64 state and command (the kernel checks the shapes: cheaper there than here)
        if (type(state) is _ND and type(command) is _ND and state.ndim == 1 and command.ndim == 1
                and state.dtype is _F64 and command.dtype is _F64 and self._single_ok):
            fast = self._filter_one(state, command)  # None: a case the general path decides (and raises on)
            if fast is not None:
                return fast
        fused = self._fused_kernel()
        states, w_nom, single = _batch(state, command, self._state_dim, check_finite=fused is None)
        n, J = len(states), len(self.model.row_names)
        out = _Outputs.empty(n, J)
        relaxed = self.backup == "relaxed"
        if fused is not None:  # rows, solve, backup and diagnostics in one compiled call (the hot path of training)
            rows = out.rows
            if fused(np.ascontiguousarray(states), np.ascontiguousarray(w_nom), self._par, relaxed, self._triples,
                     *out) < 0:
                raise ValueError("state must be finite (the filter needs the true state)")
        else:
            rows = self.model.rows(states)
            A, b = np.ascontiguousarray(rows.A, dtype=float), np.ascontiguousarray(rows.b, dtype=float)
            solve = self.solver == "exact"
            if not solve:  # a qpsolvers backend: its answer is checked, never trusted; the rest is compiled
                low, high = self.model.command_low, self.model.command_high
                w_ref = np.where(np.isfinite(w_nom).all(axis=1)[:, None], w_nom, 0.0)  # invalid: "stop"
                w = solve_qpsolvers(A, b, w_ref, self.weights, low, high, self.solver, **self.solver_options)
                answered = meets_rows(A, b, w, low, high)
                out.w[:] = np.where(answered[:, None], np.clip(w, low, high), np.nan)
                out.status[:] = np.where(answered, ACTIVE, INFEASIBLE)
                out.status[answered & np.all(np.abs(out.w - w_ref) <= 1e-9 * (1 + np.abs(w_ref)), axis=1)] = INACTIVE
            _decide_into(out, A, b, np.ascontiguousarray(w_nom), self._par, MODE_FILTER if solve else MODE_CHECKED,
                         relaxed, self._triples)
            out.values[:], out.barrier[:] = rows.values, rows.barrier
        if not relaxed and out.backup.any():  # the paper's viable law where the rows fail (numpy, rare)
            failed = ~np.isfinite(out.w).all(axis=1)  # left NaN by the compiled loop for the law
            if failed.any():
                sub = Rows(rows.A[failed], rows.b[failed], rows.values[failed], rows.barrier[failed])
                out.w[failed] = self.model.backup_command(states[failed], sub)
                _decide_into(out, np.ascontiguousarray(rows.A, dtype=float), np.ascontiguousarray(rows.b, dtype=float),
                             np.ascontiguousarray(w_nom), self._par, MODE_DIAGNOSE, relaxed, self._triples)
        info = {"u_nom": out.u_nom, "u_applied": out.u_applied, "intervened": out.intervened,
                "status": STATUS_NAMES[out.status], "backup": out.backup, "invalid_command": out.invalid,
                "active_rows": out.active, "constraints": out.values, "barrier": out.barrier, "margins": out.margins,
                "correction": out.correction, "violation": out.violation, "backup_reason": REASON_NAMES[out.reason]}
        return _unbatch(out.w, info, single)

    @property
    def _par(self) -> np.ndarray:
        """``(1, 6)``: weights, command_low, command_high (the compiled loop's shared parameters)."""
        if "_par_array" not in self.__dict__:
            par = pack_parameters(self.weights, self.model.command_low, self.model.command_high)
            par.flags.writeable = False
            self.__dict__["_par_array"] = par
        return self.__dict__["_par_array"]

    @property
    def _triples(self) -> np.ndarray:
        return _triples(len(self.model.row_names) + 4)

    def _filter_one(self, state: np.ndarray, command: np.ndarray):
        """One float64 state ``(6,)`` and command ``(2,)``: the compiled call of :func:`_make_single` (the same
        per-state kernels as the batch path, so the same bits), writing into fresh arrays (never a view a later
        call overwrites). None where the general path must decide: no compiled kernel, a wrong shape, a non-finite
        state."""
        one = self._one
        if one is None:
            one = self._single_kernel()
            if one is None:
                return None
        kernel, work, n_f, J, values, barrier, margins = one
        f, active = np.empty(n_f), np.empty(J, _BOOL)
        code = kernel(state, command, f, active, work)
        if code < 0:
            return None
        status, reason, intervened, backup, invalid = _LABELS[code]
        info = {"u_nom": f[_U_NOM], "u_applied": f[_U_APPLIED], "intervened": intervened, "status": status,
                "backup": backup, "invalid_command": invalid, "active_rows": active, "constraints": f[values],
                "barrier": f[barrier], "margins": f[margins], "correction": f[_CORRECTION],
                "violation": f[_VIOLATION] if backup else _NO_VIOLATION, "backup_reason": reason}
        return f[_W], info

    def _single_kernel(self):
        """Build (once: the model's parameters are fixed) what :meth:`_filter_one` calls: the kernel of
        :func:`_make_single`, its work buffer (the parameters and the scratch), the sizes and slices of its outputs;
        None without a compiled kernel."""
        if self._fused_kernel() is None:
            self._single_ok = False
            return None
        J = len(self.model.row_names)
        work = _single_work(self._par, self.backup == "relaxed", J)
        v, m = _ROWS_START + J, _ROWS_START + 2 * J
        self._one = (_make_single(self.model.compiled_rows(), J), work, _ROWS_START + 3 * J, J, slice(_ROWS_START, v),
                     slice(v, m), slice(m, m + J))
        return self._one

    def _fused_kernel(self):
        """The compiled rows + exact solve + backup + diagnostics call, when the model has compiled rows (else
        None: the model's rows, then the same compiled decision and diagnostics loops)."""
        if "_fused" not in self.__dict__:  # looked up once: the model's parameters are fixed
            rows_kernel = self.model.compiled_rows() if hasattr(self.model, "compiled_rows") else None
            usable = self.solver == "exact" and rows_kernel is not None
            self._fused = _make_fused(rows_kernel) if usable else None
        return self._fused

    def feasibility(self, states) -> np.ndarray:
        """The least violation of the rows at each state (normalised command units): 0 where some command
        in the box meets every row, > 0 where none does (there the filter can only run its backup).

        This says *which* states a declared set leaves without a safe command, e.g.
        ``flt.feasibility(sample_viable_states(10_000, 0))`` for the share of K at rest.

        :param states: ``(N, 6)`` (estimated) states
        """
        s = np.atleast_2d(np.asarray(states, dtype=float))
        rows = self.model.rows(s)
        t_star, _ = least_violation(rows.A, rows.b, self.model.command_low, self.model.command_high)
        return np.maximum(t_star, 0.0)


class _Outputs(NamedTuple):
    """The arrays the compiled loops fill, in the order of the fused kernel's arguments (fresh per call: the
    diagnostics are returned without a copy)."""

    A: np.ndarray
    b: np.ndarray
    values: np.ndarray
    barrier: np.ndarray
    w: np.ndarray
    status: np.ndarray
    invalid: np.ndarray
    backup: np.ndarray
    reason: np.ndarray
    violation: np.ndarray
    margins: np.ndarray
    active: np.ndarray
    correction: np.ndarray
    intervened: np.ndarray
    u_nom: np.ndarray
    u_applied: np.ndarray

    @classmethod
    def empty(cls, n: int, J: int) -> "_Outputs":
        e = np.empty
        return cls(e((n, J, 2)), e((n, J)), e((n, J)), e((n, J)), e((n, 2)), e(n, np.int8), e(n, np.bool_),
                   e(n, np.bool_), e(n, np.int8), e(n), e((n, J)), e((n, J), np.bool_), e(n), e(n, np.bool_),
                   e((n, 2)), e((n, 2)))

    @property
    def rows(self) -> Rows:
        return Rows(self.A, self.b, self.values, self.barrier)


#: ``info["backup_reason"]`` by code: the order of :data:`~safety_filter.qp.REASON_NONE` ... ``REASON_INVALID``
REASON_NAMES = np.array(["", "infeasible", "solver", "invalid_command"])
_REASON_SCALARS = tuple(REASON_NAMES)  # numpy str scalars, as indexing the labels gives on the batch path
#: the single-state kernel's ``status + 4 reason + 16 intervened`` -> ``info``'s status, backup_reason,
#: intervened, backup and invalid_command, as the batch path gives them (numpy scalars; backup is the status
#: "backup", invalid_command the reason "invalid_command")
_LABELS = tuple((_STATUS_SCALARS[code & 3] if (code & 3) < 3 else None, _REASON_SCALARS[(code >> 2) & 3],
                 np.bool_(code >> 4), np.bool_((code & 3) == _BACKUP), np.bool_((code >> 2) & 3 == REASON_INVALID))
                for code in range(32))
_NO_VIOLATION = np.float64(0.0)  # info["violation"] without backup (decide writes 0 there)


def _decide_into(out: _Outputs, A, b, w_nom, par, mode: int, relaxed: bool, triples) -> None:
    """:func:`~safety_filter.qp.decide` on rows computed outside (a model without compiled rows, a backend)."""
    decide(A, b, w_nom, par, FEAS_TOL, mode, relaxed, triples, out.w, out.status, out.invalid, out.backup, out.reason,
           out.violation, _NONE_B, _NONE_F, out.margins, out.active, out.correction, out.intervened, out.u_nom,
           out.u_applied)


@lru_cache(maxsize=32)
def _make_fused(rows_kernel):
    """One compiled call: the model's rows, then :func:`~safety_filter.qp.decide` (QP, backup, diagnostics);
    returns -1 (and decides nothing) if a state is not finite."""
    import numba

    tol = FEAS_TOL

    def fused(S, w_nom, par, relaxed, triples, A, b, values, barrier, w, status, invalid, backup, reason, violation,
              margins, active, correction, intervened, u_nom, u_applied):
        for i in range(S.shape[0]):
            for k in range(S.shape[1]):
                if not np.isfinite(S[i, k]):
                    return -1
        rows_kernel(S, A, b, values, barrier)
        none_b, none_f = np.empty((1, 1), dtype=np.bool_), np.empty((1, 1))
        decide(A, b, w_nom, par, tol, MODE_FILTER, relaxed, triples, w, status, invalid, backup, reason, violation,
               none_b, none_f, margins, active, correction, intervened, u_nom, u_applied)
        return 0

    return numba.njit(fused)


#: the single-state kernel's float outputs ``f``: fixed entries first, then the three (J,) row arrays
_W, _U_APPLIED, _U_NOM, _CORRECTION, _VIOLATION, _ROWS_START = slice(0, 2), slice(2, 4), slice(4, 6), 6, 7, 8


@lru_cache(maxsize=32)
def _make_single(rows_kernel, J: int):
    """:func:`_make_fused` for one state ``s`` (6,) and command ``c`` (2,): ``single(s, c, f, active, work)``.

    The same compiled loops on the same numbers as the batch path, so the same bits; built for speed, since
    the call's overhead is most of a single filter call: five arguments (the filter's parameters and its
    scratch in one buffer ``work`` of :func:`_single_work`), no allocation (the scratch of the rows and of
    :func:`~safety_filter.qp.decide_with_scratch` is carved from ``work``: the call holds the GIL, so calls
    of one filter never interleave) and no reference counting (:func:`_borrowed_view`).

    Writes the fresh ``f`` (``8 + 3 J``): ``w, u_applied, u_nom, correction, violation, values, barrier,
    margins`` and ``active`` (J,): the active rows; returns ``status + 4 reason + 16 intervened`` (the
    entries of :data:`_LABELS`), or -1 for a state not of shape (6,) or not finite, or a command not of shape
    (2,) (the general path raises), or, with the viable-law backup, a failed solve (the general path runs
    that law).
    """
    import numba

    tol = FEAS_TOL
    triples = _triples(J + 4)
    v, m, e = _ROWS_START + J, _ROWS_START + 2 * J, _ROWS_START + 3 * J
    rows_at, scratch_at, codes_at, _ = _single_work_layout(J)
    borrowed = _borrowed_view()

    def single(s, c, f, active, work):
        if s.shape[0] != 6 or c.shape[0] != 2:
            return -1
        s, c, f, active, work = borrowed(s), borrowed(c), borrowed(f), borrowed(active), borrowed(work)
        for k in range(6):
            if not np.isfinite(s[k]):
                return -1
        par, relaxed = work[None, 0:6], work[6] != 0.0
        # the (1, n) arrays of the batch loops as views a[None, :] (a reshape costs a call): only A needs one
        S, w_nom = s[None, :], c[None, :]
        A, b = work[rows_at:rows_at + 2 * J].reshape((1, J, 2)), work[None, rows_at + 2 * J:scratch_at]
        rows_kernel(S, A, b, f[None, _ROWS_START:v], f[None, v:m])
        codes = work[codes_at:codes_at + 1].view(np.int8)
        flags = work[codes_at + 1:codes_at + 2].view(np.bool_)
        decide_with_scratch(work[scratch_at:codes_at], A, b, w_nom, par, tol, MODE_FILTER, relaxed, triples,
                            f[None, _W], codes[0:1], flags[0:1], flags[1:2], codes[1:2],
                            f[_VIOLATION:_VIOLATION + 1], flags[None, 3:4], work[None, codes_at + 2:codes_at + 3],
                            f[None, m:e], active[None, :], f[_CORRECTION:_CORRECTION + 1], flags[2:3],
                            f[None, _U_NOM], f[None, _U_APPLIED])
        if not (np.isfinite(f[0]) and np.isfinite(f[1])):  # the viable-law backup: the general path runs it
            return -1
        return codes[0] + 4 * codes[1] + 16 * flags[2]

    return numba.njit(single)


def _single_work_layout(J: int) -> tuple[int, int, int, int]:
    """Where a :func:`_make_single` kernel's ``work`` holds A (J, 2) and b (J), decide's scratch and the codes,
    and its size: first the parameters (6) and the relaxed flag, last one float64 of int8 codes (status,
    reason), one of flags (invalid, backup, intervened, a placeholder) and a placeholder."""
    rows_at = 7
    scratch_at = rows_at + 3 * J
    codes_at = scratch_at + decide_work_size(J)
    return rows_at, scratch_at, codes_at, codes_at + 3


def _single_work(par: np.ndarray, relaxed: bool, J: int) -> np.ndarray:
    """A filter's ``work`` for its :func:`_make_single` kernel: its parameters ``par`` (1, 6) and ``relaxed``,
    then the kernel's scratch."""
    work = np.zeros(_single_work_layout(J)[3])
    work[0:6], work[6] = par[0], float(relaxed)
    return work


@lru_cache(maxsize=1)
def _borrowed_view():
    """A numba intrinsic: ``borrowed(a)``, the array ``a`` without its reference count (no NRT meminfo).

    numba counts references to an array atomically at each view and call, some fifty times in one
    :func:`_make_single` call: more time than the rows and the solve together. A borrowed array and its views
    are not counted; valid only while the caller holds ``a`` (the arguments of a call, for that call).
    """
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def borrowed(typingctx, array):
        def codegen(context, builder, signature, args):
            source = context.make_array(array)(context, builder, value=args[0])
            view = context.make_array(array)(context, builder)
            cgutils.copy_struct(view, source)
            view.meminfo = cgutils.get_null_value(view.meminfo.type)
            view.parent = cgutils.get_null_value(view.parent.type)
            return view._getvalue()

        return array(array), codegen

    return borrowed


def default_sampled_data_margin(dt: float) -> tuple[float, float]:
    """The rows' tightening for a command held over ``dt``: ``(0.1 dt, 0.4 dt)``, i.e. at dt = 0.05 s a
    margin of 0.005 (units of h') plus 2% of each row's norm in normalised command units.

    Both scale with the period, as the drift of a row's derivative within it does. Their values come
    from the Monte-Carlo campaign (``scripts/monte_carlo_filter.py``): with no margin 20-34% of the
    adversarial and convergent episodes exceed K (by <= 1.1e-4 in still water); with the constant part
    alone one episode in 60,000 did (an adversary against the steep row c2 near tan's pole, under the
    current); with both, none.
    """
    return 0.1 * dt, 0.4 * dt


class SwitchingFilter:
    """The paper's switching law (26) ((33) under a current) applied to any command: the baseline.

    ``w = sigma* w_cmd + (1 - sigma*) w_viab_{j*}``, ``sigma* = min_j sigma_j(c_j)`` (23), with the
    viable laws of :mod:`safety_filter.paper_laws` (shared with :class:`agents.analytic.SwitchingController`).

    :param sensor: the sensor that defines K
    :param task: critical values and gains of the viable laws
    :param u_max: command bound [m/s] (the output is clipped to it)
    :param r_max: command bound [rad/s]
    :param constraint_ids: the constraints that switch: the paper's (1, 2, 3, 4); add 5 for the domain
    """

    def __init__(self, sensor: SensorParams = SensorParams(), task: TaskParams = TaskParams(), u_max: float = 0.3,
                 r_max: float = 0.6, constraint_ids=(1, 2, 3, 4)):
        ids = tuple(int(j) for j in constraint_ids)
        if not ids or any(j not in (1, 2, 3, 4, 5) for j in ids):
            raise ValueError(f"constraint_ids={constraint_ids!r} is not allowed: a subset of (1, 2, 3, 4, 5)")
        self.sensor, self.task = sensor, task
        self.constraint_ids = ids
        self.command_low = np.array([-u_max, -r_max])
        self.command_high = np.array([u_max, r_max])
        self.weights = 1.0 / self.command_high ** 2

    @classmethod
    def from_env(cls, env, constraint_ids=(1, 2, 3, 4)) -> "SwitchingFilter":
        cfg = env.unwrapped.config
        if cfg.action_type != "velocity":
            raise ValueError("the safety filter filters commanded velocities: use action_type='velocity'")
        return cls(cfg.sensor, cfg.task, cfg.u_max, cfg.r_max, constraint_ids)

    def filter(self, state, command) -> tuple[np.ndarray, dict[str, Any]]:
        """Filter one command ``(2,)`` at ``(6,)``, or a batch. A NaN/inf command (the backup) gets the
        viable law of ``j*`` alone where some ``sigma_j < 1``, and "stop" elsewhere."""
        states, w_nom, single = _batch(state, command)
        invalid = ~np.all(np.isfinite(w_nom), axis=1)
        w_ref = np.where(invalid[:, None], 0.0, w_nom)
        eta = states[:, :3]
        law = switching_law(eta, np.zeros((len(eta), 2)), (w_ref[:, 0], w_ref[:, 1], 0.0, 0.0), self.task,
                            self.sensor, constraint_ids=self.constraint_ids)
        u, r = law.u, law.r
        if invalid.any():  # no command to blend: the viable law of j* near a boundary, else stop
            j_star = np.asarray(self.constraint_ids)[np.argmin(law.sigma, axis=1)]
            u_v, r_v = viable_command(j_star, eta, self.task)
            near = law.sigma_star < 1.0
            u = np.where(invalid, np.where(near, u_v, 0.0), u)
            r = np.where(invalid, np.where(near, r_v, 0.0), r)
        sigma_star = law.sigma_star
        w = np.clip(np.stack([u, r], axis=-1), self.command_low, self.command_high)
        status = np.where(invalid, _BACKUP, np.where(sigma_star < 1.0, ACTIVE, INACTIVE))
        ids = np.asarray(self.constraint_ids) - 1
        c = viability_constraints(eta, self.sensor)[:, ids]
        delta = np.where(invalid[:, None], 0.0, w - w_ref)
        correction = np.sqrt(np.einsum("nk,k,nk->n", delta, self.weights, delta))
        info = {
            "u_nom": w_nom.copy(), "u_applied": w.copy(), "intervened": invalid | (correction > 1e-12),
            "status": STATUS_NAMES[status], "backup": status == _BACKUP, "invalid_command": invalid,
            "active_rows": law.sigma < 1.0, "constraints": c, "barrier": c, "margins": -c,
            "correction": correction, "violation": np.zeros(len(w)),
            "backup_reason": np.where(invalid, "invalid_command", ""),
        }
        return _unbatch(w, info, single)
