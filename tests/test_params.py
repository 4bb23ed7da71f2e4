"""Parameters: the defaults of docs/model.md, and every impossible value rejected with a clear message."""

import math

import pytest

from viable_marine_env import SensorParams, TaskParams, VehicleParams, ultimate_bound


def test_defaults_are_the_spec_values():
    v = VehicleParams()
    assert (v.m11, v.m22, v.m33) == (1.94, 6.05, 0.0118)
    assert (v.X_u, v.X_uu, v.Y_v, v.Y_vv, v.N_r, v.N_rr) == (-0.95, -6.04, -5.87, -30.73, -0.023, -0.45)
    assert (v.l, v.f_max) == (0.1, 4.0)
    s = SensorParams()
    assert s.alpha == pytest.approx(math.radians(30)) and (s.y_T, s.L_min, s.L_max) == (0.1, 0.3, 1.5)
    assert s.psi_max == pytest.approx(math.radians(60))
    t = TaskParams()
    assert t.eta_d == (-0.5, 0.0, 0.0) and t.d == 0.5
    assert (t.k1, t.mu, t.k2, t.k_u, t.k_r, t.k, t.c_star, t.final_ball) == (0.15, 2.0, 0.4, 2.0, 4.0, 1.0, -0.1, 0.1)


@pytest.mark.parametrize(
    "cls, kwargs, name",
    [
        (VehicleParams, {"m11": 0.0}, "m11"),
        (VehicleParams, {"m22": -1.0}, "m22"),
        (VehicleParams, {"m33": 0.0}, "m33"),
        (VehicleParams, {"X_u": 0.1}, "X_u"),
        (VehicleParams, {"X_uu": 1.0}, "X_uu"),
        (VehicleParams, {"Y_v": 2.0}, "Y_v"),
        (VehicleParams, {"Y_vv": 0.5}, "Y_vv"),
        (VehicleParams, {"N_r": 0.01}, "N_r"),
        (VehicleParams, {"N_rr": 0.01}, "N_rr"),
        (VehicleParams, {"l": 0.0}, "l"),
        (VehicleParams, {"f_max": -4.0}, "f_max"),
        (VehicleParams, {"f_max": 0.0}, "f_max"),
        (VehicleParams, {"m11": float("nan")}, "m11"),
        (VehicleParams, {"m11": float("inf")}, "m11"),
        (SensorParams, {"alpha": 0.0}, "alpha"),
        (SensorParams, {"alpha": math.pi / 2}, "alpha"),
        (SensorParams, {"alpha": -0.2}, "alpha"),
        (SensorParams, {"alpha": 2.0}, "alpha"),
        (SensorParams, {"y_T": 0.0}, "y_T"),
        (SensorParams, {"y_T": -0.1}, "y_T"),
        (SensorParams, {"L_min": 1.5, "L_max": 1.5}, "L_max"),
        (SensorParams, {"L_min": 2.0, "L_max": 1.5}, "L_max"),
        (SensorParams, {"L_min": 0.0}, "L_min"),
        (TaskParams, {"d": 0.0}, "d"),
        (TaskParams, {"k1": -0.1}, "k1"),
        (TaskParams, {"c_star": 0.1}, "c_star"),
        (TaskParams, {"lambda_f": 1.0}, "lambda_f"),
        (TaskParams, {"p": (0.0, 0.0)}, "p"),
    ],
)
def test_impossible_values_name_the_parameter_and_the_range(cls, kwargs, name):
    with pytest.raises(ValueError) as err:
        cls(**kwargs)
    message = str(err.value)
    assert message.startswith(f"{name}=")
    assert "must be" in message


def test_zero_drag_is_allowed_and_params_are_hashable():
    v = VehicleParams(X_u=0.0, N_r=0.0)
    assert hash(v) == hash(VehicleParams(X_u=0.0, N_r=0.0))


def test_ultimate_bound_c4():
    assert ultimate_bound(0.05) == pytest.approx(math.atanh(0.05 / 0.15) / 2.0)
    assert ultimate_bound(0.05) == pytest.approx(0.1733, abs=1e-4)
    with pytest.raises(ValueError, match="delta_max"):
        ultimate_bound(0.2)
