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
from .qp import (ACTIVE, FEAS_TOL, INACTIVE, INFEASIBLE, OSQP_TIGHT, FilterStatus, _compiled_kernel,
                 check_solver_options, least_violation, meets_rows, solve_batch, solve_qpsolvers)

__all__ = ["QPSafetyFilter", "SwitchingFilter", "STATUS_NAMES", "FilterStatus"]

STATUS_NAMES = np.array([status.label for status in FilterStatus])
_BACKUP = FilterStatus.BACKUP
_MARINE_STATE = "[x, y, psi, u_r, v_r, r]"
_F64 = np.dtype(np.float64)
_STATUS_SCALARS = tuple(STATUS_NAMES)  # numpy str scalars, as indexing the labels gives on the batch path
_NO_REASON = np.full(1, "", dtype="<U15")[0]


def _batch(state, command, state_dim: int | None = 6):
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
    if not np.isfinite(s2).all():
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
        if (self._single_ok and type(state) is np.ndarray and type(command) is np.ndarray  # noqa: E721
                and state.shape == (6,) and command.shape == (2,) and state.dtype == _F64 and command.dtype == _F64):
            fast = self._filter_one(state, command)  # None: a case the general path decides (and raises on)
            if fast is not None:
                return fast
        states, w_nom, single = _batch(state, command, self._state_dim)
        invalid = ~np.isfinite(w_nom).all(axis=1)
        w_ref = np.where(invalid[:, None], 0.0, w_nom) if invalid.any() else w_nom  # invalid: "stop"
        fused = self._fused_kernel()
        if fused is not None:  # rows, solve and diagnostics in one compiled loop (the hot path of training)
            out = _fused_call(fused, states, w_ref, self.weights, self.model.command_low, self.model.command_high,
                              len(self.model.row_names))
            rows, w, status = out.rows, out.w, out.status
            if not (invalid.any() or (status == INFEASIBLE).any()):
                info = {"u_nom": w_nom.copy(), "u_applied": w.copy(), "intervened": out.correction > 1e-12,
                        "status": STATUS_NAMES[status], "backup": np.zeros(len(w), dtype=bool),
                        "invalid_command": invalid, "active_rows": out.active, "constraints": rows.values,
                        "barrier": rows.barrier, "margins": out.margins, "correction": out.correction,
                        "violation": np.zeros(len(w)), "backup_reason": np.full(len(w), "", dtype="<U15")}
                return _unbatch(w, info, single)
        elif self.solver == "exact":
            rows = self.model.rows(states)
            sol = solve_batch(rows.A, rows.b, w_ref, self.weights, self.model.command_low, self.model.command_high)
            w, status = sol.w, sol.status.astype(np.int8)
        else:
            rows = self.model.rows(states)
            low, high = self.model.command_low, self.model.command_high
            w = solve_qpsolvers(rows.A, rows.b, w_ref, self.weights, low, high, self.solver, **self.solver_options)
            answered = meets_rows(rows.A, rows.b, w, low, high)  # a backend's answer is checked, never trusted
            w = np.where(answered[:, None], np.clip(w, low, high), np.nan)
            status = np.where(answered, ACTIVE, INFEASIBLE).astype(np.int8)
            kept = status == ACTIVE
            status[kept & np.all(np.abs(w - w_ref) <= 1e-9 * (1 + np.abs(w_ref)), axis=1)] = INACTIVE
        failed = (status == INFEASIBLE) | ~np.isfinite(w).all(axis=1)
        violation = np.zeros(len(w))
        if failed.any():
            w[failed], violation[failed] = self._backup(states[failed], rows, failed, w_ref[failed])
        status = np.where(failed | invalid, _BACKUP, status)
        info = self._info(w_nom, w, status, invalid, rows, violation)
        info["backup_reason"] = np.where(invalid, "invalid_command", np.where(
            ~failed, "", np.where(violation > FEAS_TOL, "infeasible", "solver")))
        return _unbatch(w, info, single)

    def _filter_one(self, state: np.ndarray, command: np.ndarray):
        """One float64 state ``(6,)`` and command ``(2,)``: the fused loop of :func:`_make_single` (the same
        kernels on the same numbers as the batch path, so the same bits), with the diagnostics built from a
        fresh copy of its output buffer (never a view a later call overwrites). None where the general path
        must decide: no compiled kernel, a non-finite state or command, or an infeasible problem."""
        if "_single" not in self.__dict__:  # looked up once: the model's parameters are fixed
            fused = self._fused_kernel()
            J = len(self.model.row_names)
            self._single = None if fused is None else _make_single(self.model.compiled_rows(), _compiled_kernel())
            self._single_par = np.stack([self.weights, self.model.command_low, self.model.command_high]).astype(float)
            self._single_f, self._single_b = np.empty(6 + 3 * J + 1), np.empty(J, dtype=np.bool_)
        if self._single is None:
            self._single_ok = False
            return None
        status = self._single(state, command, self._single_par, self._single_f, self._single_b)
        if status < 0 or status == INFEASIBLE:
            return None
        f, active = self._single_f.copy(), self._single_b.copy()
        J = len(active)
        correction = f[6 + 3 * J]
        info = {"u_nom": f[4:6], "u_applied": f[2:4], "intervened": correction > 1e-12,
                "status": _STATUS_SCALARS[status], "backup": np.False_, "invalid_command": np.False_,
                "active_rows": active, "constraints": f[6:6 + J], "barrier": f[6 + J:6 + 2 * J],
                "margins": f[6 + 2 * J:6 + 3 * J], "correction": correction, "violation": np.float64(0.0),
                "backup_reason": _NO_REASON}
        return f[0:2], info

    def _fused_kernel(self):
        """The compiled rows + exact solve + diagnostics loop, when the model has compiled rows and numba is
        installed (else None: the same steps run one by one)."""
        if "_fused" not in self.__dict__:  # looked up once: the model's parameters are fixed
            rows_kernel = self.model.compiled_rows() if hasattr(self.model, "compiled_rows") else None
            solve_kernel = _compiled_kernel()
            usable = self.solver == "exact" and rows_kernel is not None and solve_kernel is not None
            self._fused = _make_fused(rows_kernel, solve_kernel) if usable else None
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

    def _backup(self, states, rows, mask, w_ref):
        sub_A, sub_b = rows.A[mask], rows.b[mask]
        low, high = self.model.command_low, self.model.command_high
        t_star, w_star = least_violation(sub_A, sub_b, low, high)
        if self.backup == "viable_law":
            sub = Rows(sub_A, sub_b, rows.values[mask], rows.barrier[mask])
            return self.model.backup_command(states, sub), np.maximum(t_star, 0.0)
        # the relaxed QP: every row loosened by the least violation (feasible by construction)
        norm = np.linalg.norm(sub_A, axis=2)
        relaxed = solve_batch(sub_A, sub_b + (np.maximum(t_star, 0.0)[:, None] + 1e-9) * norm, w_ref,
                              self.weights, low, high)
        w = np.where((relaxed.status == INFEASIBLE)[:, None] | ~np.isfinite(relaxed.w), w_star, relaxed.w)
        return w, np.maximum(t_star, 0.0)

    def _info(self, w_nom, w, status, invalid, rows, violation) -> dict[str, Any]:
        # two command entries: written out, cheaper than einsum/norm on the small batches of training
        d_u, d_r = w[:, 0] - w_nom[:, 0], w[:, 1] - w_nom[:, 1]
        correction = np.sqrt(self.weights[0] * d_u * d_u + self.weights[1] * d_r * d_r)
        if invalid.any():
            correction[invalid] = 0.0
        A_u, A_r = rows.A[..., 0], rows.A[..., 1]
        margins = rows.b - (A_u * w[:, :1] + A_r * w[:, 1:])
        row_norm = np.hypot(A_u, A_r)
        return {
            "u_nom": w_nom.copy(),
            "u_applied": w.copy(),
            "intervened": invalid | (status == _BACKUP) | (correction > 1e-12),
            "status": STATUS_NAMES[status],
            "backup": status == _BACKUP,
            "invalid_command": invalid,
            "active_rows": margins <= 1e-8 * (1.0 + row_norm),
            "constraints": rows.values,
            "barrier": rows.barrier,
            "margins": margins,
            "correction": correction,
            "violation": violation,
        }


class _FusedResult(NamedTuple):
    rows: Rows
    w: np.ndarray
    status: np.ndarray
    margins: np.ndarray
    active: np.ndarray
    correction: np.ndarray


@lru_cache(maxsize=32)
def _make_fused(rows_kernel, solve_kernel):
    """One compiled call: the model's rows, the exact solve (:func:`~safety_filter.qp.solve_batch`'s loop),
    then the row slacks, the active rows and the correction, as :meth:`QPSafetyFilter._info` computes them."""
    import numba

    def fused(S, w_cmd, weights, low, high, tol, A, b, values, barrier, w, status, active_all, mult, margins,
              active, correction):
        rows_kernel(S, A, b, values, barrier)
        solve_kernel(A, b, w_cmd, weights, low, high, tol, w, status, active_all, mult)
        n, J = b.shape
        for i in range(n):
            d_u, d_r = w[i, 0] - w_cmd[i, 0], w[i, 1] - w_cmd[i, 1]
            correction[i] = np.sqrt(weights[0] * d_u * d_u + weights[1] * d_r * d_r)
            for j in range(J):
                a_u, a_r = A[i, j, 0], A[i, j, 1]
                margins[i, j] = b[i, j] - (a_u * w[i, 0] + a_r * w[i, 1])
                active[i, j] = margins[i, j] <= 1e-8 * (1.0 + np.sqrt(a_u * a_u + a_r * a_r))

    return numba.njit(fused)


@lru_cache(maxsize=32)
def _make_single(rows_kernel, solve_kernel):
    """:func:`_make_fused` for one state ``s`` (6,) and command ``c`` (2,), with its scratch arrays made inside
    (five arguments instead of seventeen: the call's overhead is most of a single filter call). Same kernels,
    same argument types (so the same compiled code and bits) as the batch path.

    ``par`` (3, 2): weights, command_low, command_high. Writes ``f``: ``w, w, c, values, barrier, margins,
    correction`` and ``act``: the active rows; returns the solve's status, or -1 for a non-finite state or
    command (the caller's general path raises or runs the backup).
    """
    import numba

    tol = FEAS_TOL

    def single(s, c, par, f, act):
        for k in range(6):
            if not np.isfinite(s[k]):
                return -1
        if not (np.isfinite(c[0]) and np.isfinite(c[1])):
            return -1
        J = act.shape[0]
        S, w_cmd = np.empty((1, 6)), np.empty((1, 2))
        for k in range(6):
            S[0, k] = s[k]
        w_cmd[0, 0], w_cmd[0, 1] = c[0], c[1]
        A, b, values, barrier = np.empty((1, J, 2)), np.empty((1, J)), np.empty((1, J)), np.empty((1, J))
        w, status = np.empty((1, 2)), np.empty(1, dtype=np.int8)
        active_all, mult = np.empty((1, J + 4), dtype=np.bool_), np.empty((1, J + 4))
        rows_kernel(S, A, b, values, barrier)
        solve_kernel(A, b, w_cmd, par[0], par[1], par[2], tol, w, status, active_all, mult)
        weights = par[0]
        d_u, d_r = w[0, 0] - w_cmd[0, 0], w[0, 1] - w_cmd[0, 1]
        f[0], f[1], f[2], f[3], f[4], f[5] = w[0, 0], w[0, 1], w[0, 0], w[0, 1], c[0], c[1]
        f[6 + 3 * J] = np.sqrt(weights[0] * d_u * d_u + weights[1] * d_r * d_r)
        for j in range(J):
            a_u, a_r = A[0, j, 0], A[0, j, 1]
            margin = b[0, j] - (a_u * w[0, 0] + a_r * w[0, 1])
            f[6 + j], f[6 + J + j], f[6 + 2 * J + j] = values[0, j], barrier[0, j], margin
            act[j] = margin <= 1e-8 * (1.0 + np.sqrt(a_u * a_u + a_r * a_r))
        return status[0]

    return numba.njit(single)


def _fused_call(fused, states, w_cmd, weights, low, high, J: int) -> _FusedResult:
    n = len(states)
    A, b, values, barrier = np.empty((n, J, 2)), np.empty((n, J)), np.empty((n, J)), np.empty((n, J))
    w, status = np.empty((n, 2)), np.empty(n, dtype=np.int8)
    active_all, mult = np.empty((n, J + 4), dtype=np.bool_), np.empty((n, J + 4))
    margins, active, correction = np.empty((n, J)), np.empty((n, J), dtype=np.bool_), np.empty(n)
    fused(np.ascontiguousarray(states), np.ascontiguousarray(w_cmd), weights, low, high, FEAS_TOL, A, b, values,
          barrier, w, status, active_all, mult, margins, active, correction)
    return _FusedResult(Rows(A, b, values, barrier), w, status, margins, active, correction)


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
