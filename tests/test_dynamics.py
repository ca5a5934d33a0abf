"""carpool.dynamics from Python: the physics of docs/equations.md, and the error contract.

Symbols and sections (§) refer to docs/equations.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import carpool
from carpool import _core, dynamics

REPO = Path(__file__).resolve().parents[1]
SEDAN = carpool.load_vehicle("sedan")
L = SEDAN["lf_m"] + SEDAN["lr_m"]


def const_inputs(n: int, *row: float) -> np.ndarray:
    return np.tile(np.array(row, dtype=np.float64), (n, 1))


# ---------------------------------------------------------------------------
# §1 kinematic model


def kinematic_radius(p: dict, delta_f: float, delta_r: float) -> tuple[float, float]:
    """(R, β) of §1 for constant steering."""
    lf, lr = p["lf_m"], p["lr_m"]
    beta = math.atan((lf * math.tan(delta_r) + lr * math.tan(delta_f)) / (lf + lr))
    return (lf + lr) / (math.cos(beta) * (math.tan(delta_f) - math.tan(delta_r))), beta


def circle_fit_error(traj: np.ndarray, radius: float, beta: float) -> float:
    """Largest |distance to the §1 circle centre − R| / R, starting at the origin with ψ=0."""
    # The CG velocity points along ψ+β = β; the centre is R to its left.
    centre = radius * np.array([-math.sin(beta), math.cos(beta)])
    dist = np.hypot(traj[:, 0] - centre[0], traj[:, 1] - centre[1])
    return float(np.max(np.abs(dist - radius)) / radius)


@pytest.mark.parametrize("vehicle", ["sedan", "compact", "light_truck"])
def test_kinematic_constant_steer_runs_on_the_exact_circle(vehicle):
    p = carpool.load_vehicle(vehicle)
    v, delta = 8.0, 0.2
    radius, beta = kinematic_radius(p, delta, 0.0)
    n, dt = 400, 0.02  # 64 m, more than one lap of a ~13 m radius
    traj = dynamics.simulate("kinematic", vehicle, np.zeros(3), const_inputs(n, v, delta, 0.0), dt)
    assert traj.shape == (n + 1, 3) and traj.dtype == np.float64
    assert circle_fit_error(traj, radius, beta) < 1e-8
    # ψ̇ = V/R exactly (a constant derivative is integrated exactly).
    t = np.arange(n + 1) * dt
    np.testing.assert_allclose(traj[:, 2], v * t / radius, rtol=1e-12, atol=1e-12)


def test_kinematic_rear_steer_opposite_shrinks_the_radius_as_the_formula_says():
    v, df, dr = 5.0, 0.15, -0.08
    r_front, _ = kinematic_radius(SEDAN, df, 0.0)
    radius, beta = kinematic_radius(SEDAN, df, dr)
    assert radius < 0.75 * r_front  # the formula itself shrinks it; the sim must follow
    traj = dynamics.simulate("kinematic", SEDAN, np.zeros(3), const_inputs(300, v, df, dr), 0.02)
    assert circle_fit_error(traj, radius, beta) < 1e-8
    # …and not the front-only circle.
    assert circle_fit_error(traj, r_front, kinematic_radius(SEDAN, df, 0.0)[1]) > 1e-2


def test_steering_beyond_max_steer_is_clipped():
    big = dynamics.simulate("kinematic", "sedan", np.zeros(3), const_inputs(50, 5.0, 1.2, -1.3), 0.05)
    lim = SEDAN["max_steer_rad"]
    at_limit = dynamics.simulate("kinematic", "sedan", np.zeros(3), const_inputs(50, 5.0, lim, -lim), 0.05)
    np.testing.assert_array_equal(big, at_limit)
    big = dynamics.simulate("dynamic", "sedan", np.zeros(5), const_inputs(50, 10.0, -2.0), 0.05)
    at_limit = dynamics.simulate("dynamic", "sedan", np.zeros(5), const_inputs(50, 10.0, -lim), 0.05)
    np.testing.assert_array_equal(big, at_limit)


# ---------------------------------------------------------------------------
# §4 steady state


def r_ss(p: dict, vx: float, delta: float) -> float:
    return vx * delta / (L_of(p) + dynamics.understeer_gradient(p) * vx * vx)


def L_of(p: dict) -> float:
    return p["lf_m"] + p["lr_m"]


def test_understeer_gradient_matches_the_formula():
    m, lf, lr = SEDAN["mass_kg"], SEDAN["lf_m"], SEDAN["lr_m"]
    cf, cr = SEDAN["c_alpha_front_n_per_rad"], SEDAN["c_alpha_rear_n_per_rad"]
    k = m * (lr * cr - lf * cf) / (L * cf * cr)
    assert dynamics.understeer_gradient("sedan") == pytest.approx(k, rel=1e-14)
    assert k > 0  # the sedan understeers (its preset file says K = +1.76e-3)
    assert k == pytest.approx(1.76e-3, rel=0.01)


@pytest.mark.parametrize("vx", [5.0, 20.0, 35.0])
@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_linear_model_reaches_the_steady_state_yaw_rate(vehicle, vx):
    p = carpool.load_vehicle(vehicle)
    delta = 0.02
    traj = dynamics.simulate("linear", vehicle, np.zeros(5), const_inputs(1500, vx, delta), 0.01)
    assert traj[-1, 4] == pytest.approx(r_ss(p, vx, delta), rel=1e-6)
    # …and is settled there (not passing through it).
    assert traj[-100, 4] == pytest.approx(traj[-1, 4], rel=1e-6)


@pytest.mark.parametrize("vx", [10.0, 25.0])
def test_nonlinear_model_approaches_the_steady_state_for_small_steer(vx):
    delta = 0.005
    traj = dynamics.simulate("dynamic", "sedan", np.zeros(5), const_inputs(1500, vx, delta), 0.01)
    assert traj[-1, 4] == pytest.approx(r_ss(SEDAN, vx, delta), rel=0.01)
    assert traj[-100, 4] == pytest.approx(traj[-1, 4], rel=1e-6)


# ---------------------------------------------------------------------------
# Integrators


def convergence_ratios(model: str, integrator: str, substeps: list[int]) -> list[float]:
    """Error ratios e(n)/e(2n) over a 2 s manoeuvre, against an RK4 reference with 4096 sub-steps."""
    dt, n = 0.1, 20
    t = np.arange(n) * dt
    inputs = np.column_stack([15.0 + 2.0 * np.sin(t), 0.02 + 0.05 * np.sin(2.0 * t)])
    x0 = np.array([0.0, 0.0, 0.0, 0.3, 0.1])
    ref = dynamics.simulate(model, "sedan", x0, inputs, dt, "rk4", 4096)
    errs = [np.max(np.abs(dynamics.simulate(model, "sedan", x0, inputs, dt, integrator, s) - ref)) for s in substeps]
    return [errs[i] / errs[i + 1] for i in range(len(errs) - 1)]


@pytest.mark.parametrize("model", ["dynamic", "linear"])
def test_rk4_is_fourth_order(model):
    # Sub-steps of 0.1 s / 8 and / 16: in the asymptotic range, above the reference's error.
    (ratio,) = convergence_ratios(model, "rk4", [8, 16])
    assert 12.0 <= ratio <= 20.0


@pytest.mark.parametrize("model", ["dynamic", "linear"])
def test_euler_is_first_order(model):
    (ratio,) = convergence_ratios(model, "euler", [16, 32])
    assert 1.7 <= ratio <= 2.3


def test_kinematic_rk4_is_fourth_order():
    dt, n = 0.2, 20
    t = np.arange(n) * dt
    inputs = np.column_stack([5.0 + np.sin(t), 0.3 * np.sin(t), -0.1 * np.cos(t)])
    ref = dynamics.simulate("kinematic", "sedan", np.zeros(3), inputs, dt, "rk4", 4096)
    e = [np.max(np.abs(dynamics.simulate("kinematic", "sedan", np.zeros(3), inputs, dt, "rk4", s) - ref)) for s in (2, 4)]
    assert 12.0 <= e[0] / e[1] <= 20.0


def test_substeps_equal_repeated_input_rows():
    # One period of dt with 4 sub-steps equals 4 periods of dt/4 with the row repeated.
    inputs = const_inputs(10, 12.0, 0.05)
    a = dynamics.simulate("dynamic", "sedan", np.zeros(5), inputs, 0.08, "rk4", 4)
    b = dynamics.simulate("dynamic", "sedan", np.zeros(5), np.repeat(inputs, 4, axis=0), 0.02, "rk4", 1)
    np.testing.assert_allclose(a, b[::4], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------
# Symmetry


MIRROR = np.array([1.0, -1.0, -1.0, -1.0, -1.0])  # X, Y, ψ, Vy, r


@pytest.mark.parametrize("model", ["dynamic", "linear"])
def test_negated_steering_gives_the_mirrored_trajectory(model):
    t = np.arange(300) * 0.02
    inputs = np.column_stack([np.full_like(t, 15.0) if model == "linear" else 1.0 + 3.0 * t, 0.1 * np.sin(t)])
    mirrored = inputs * np.array([1.0, -1.0])
    x0 = np.array([0.0, 0.0, 0.0, 0.05, -0.02])
    a = dynamics.simulate(model, "sedan", x0, inputs, 0.02)
    b = dynamics.simulate(model, "sedan", x0 * MIRROR, mirrored, 0.02)
    assert np.abs(a[:, 1]).max() > 1.0  # it did turn
    np.testing.assert_allclose(b, a * MIRROR, rtol=1e-12, atol=1e-12)


def test_kinematic_negated_steering_gives_the_mirrored_trajectory():
    t = np.arange(200) * 0.05
    inputs = np.column_stack([3.0 + t, 0.3 * np.sin(t), 0.1 * np.cos(t)])
    a = dynamics.simulate("kinematic", "compact", np.zeros(3), inputs, 0.05)
    b = dynamics.simulate("kinematic", "compact", np.zeros(3), inputs * np.array([1.0, -1.0, -1.0]), 0.05)
    np.testing.assert_allclose(b, a * MIRROR[:3], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_zero_steering_from_rest_stays_on_the_centreline(model):
    n = 500
    speed = np.linspace(0.0, 20.0, n)  # from rest, through the blend
    if model == "kinematic":
        inputs, x0 = np.column_stack([speed, np.zeros(n), np.zeros(n)]), np.zeros(3)
    else:
        inputs, x0 = np.column_stack([speed, np.zeros(n)]), np.zeros(5)
    traj = dynamics.simulate(model, "sedan", x0, inputs, 0.02)
    assert traj[-1, 0] > 90.0
    assert np.all(traj[:, 1:] == 0.0)  # Y, ψ (and Vy, r) exactly zero
    assert np.all(np.diff(traj[:, 0]) >= 0.0)


# ---------------------------------------------------------------------------
# §4 linearization


@pytest.mark.parametrize("vx", [4.0, 15.0, 30.0])
@pytest.mark.parametrize("vehicle", ["sedan", "suv", "compact"])
def test_linearize_matches_a_finite_difference_jacobian(vehicle, vx):
    a, b = dynamics.linearize(vehicle, vx)
    assert a.shape == (2, 2) and b.shape == (2,)

    def f(vy: float, r: float, delta: float) -> np.ndarray:
        # blend off: the pure §3 model (vx = 4 is above the default blend anyway).
        d = dynamics.derivative("dynamic", vehicle, [0.0, 0.0, 0.0, vy, r], [vx, delta], blend_speed_mps=0.0)
        return d[3:]

    h = 1e-5
    jac_x = np.column_stack(
        [(f(h, 0, 0) - f(-h, 0, 0)) / (2 * h), (f(0, h, 0) - f(0, -h, 0)) / (2 * h)]
    )
    jac_u = (f(0, 0, h) - f(0, 0, -h)) / (2 * h)
    np.testing.assert_allclose(jac_x, a, rtol=1e-6, atol=1e-8 * np.abs(a).max())
    np.testing.assert_allclose(jac_u, b, rtol=1e-6)


def test_linearize_matches_the_closed_form():
    a, b = dynamics.linearize("sedan", 20.0)
    m, iz, lf, lr = SEDAN["mass_kg"], SEDAN["yaw_inertia_kgm2"], SEDAN["lf_m"], SEDAN["lr_m"]
    cf, cr = SEDAN["c_alpha_front_n_per_rad"], SEDAN["c_alpha_rear_n_per_rad"]
    vx = 20.0
    expected = np.array(
        [
            [-(cf + cr) / (m * vx), (lr * cr - lf * cf) / (m * vx) - vx],
            [(lr * cr - lf * cf) / (iz * vx), -(lf**2 * cf + lr**2 * cr) / (iz * vx)],
        ]
    )
    np.testing.assert_allclose(a, expected, rtol=1e-14)
    np.testing.assert_allclose(b, [cf / m, lf * cf / iz], rtol=1e-14)


# ---------------------------------------------------------------------------
# Low-speed blend


def test_stop_and_go_through_zero_speed_stays_finite_and_continuous():
    dt, delta = 0.01, 0.1
    ramp = np.linspace(0.0, 10.0, 501)  # ±2 m/s² over 5 s
    vx = np.concatenate([ramp, ramp[::-1], np.zeros(100), ramp])
    traj = dynamics.simulate("dynamic", "sedan", np.zeros(5), np.column_stack([vx, np.full_like(vx, delta)]), dt)
    assert np.all(np.isfinite(traj))
    step = np.abs(np.diff(traj, axis=0))
    # Continuity bound. On the kinematic branch r = Vx·tan δ/L and Vy = lr·r, so under
    # the ±2 m/s² ramp they change by a·tan δ/L·dt (r) and lr times that (Vy) per step;
    # the dynamic branch's steady state (r_ss) has a smaller slope. Allow twice that.
    dr = 2.0 * 2.0 * math.tan(delta) / L * dt
    assert step[:, 4].max() <= dr
    assert step[:, 3].max() <= SEDAN["lr_m"] * dr
    # The pose moves at most at the speed of the CG (row i is held over step i).
    vy_max = np.maximum(np.abs(traj[:-1, 3]), np.abs(traj[1:, 3]))
    assert np.all(np.hypot(step[:, 0], step[:, 1]) <= np.hypot(vx, vy_max) * dt * (1 + 1e-9))
    # At standstill the lateral states have relaxed to the kinematic ones (0), and the car stays put.
    still = traj[1002 + 50 : 1002 + 100]
    assert np.abs(still[:, 3:]).max() < 1e-6
    assert np.ptp(still[:, 0]) < 1e-6 and np.ptp(still[:, 1]) < 1e-6
    # It drove a curve and came back up to speed.
    assert abs(traj[-1, 2]) > 1.0 and traj[-1, 4] == pytest.approx(r_ss(SEDAN, 10.0, delta), rel=0.05)
    # The bound catches a missing blend: with the dynamic model kept down to 0.05 m/s its
    # 1/Vx terms (time constants ∝ Vx) make the step response jump far beyond it.
    stiff = dynamics.simulate(
        "dynamic", "sedan", np.zeros(5), np.column_stack([vx, np.full_like(vx, delta)]), dt, blend_speed_mps=0.05
    )
    assert np.abs(np.diff(stiff[:, 4])).max() > 10 * dr


@pytest.mark.parametrize("vx", [0.0, 1e-3, 3.0])
def test_the_blended_derivative_is_continuous_in_speed(vx):
    state = [0.0, 0.0, 0.3, 0.1, 0.2]
    lo = dynamics.derivative("dynamic", "sedan", state, [max(vx - 1e-9, 0.0), 0.1])
    hi = dynamics.derivative("dynamic", "sedan", state, [vx + 1e-9, 0.1])
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    np.testing.assert_allclose(hi, lo, rtol=0, atol=1e-7)


def test_above_the_blend_speed_the_dynamic_model_is_unblended():
    inputs = const_inputs(200, 12.0, 0.05)
    a = dynamics.simulate("dynamic", "sedan", np.zeros(5), inputs, 0.01)
    b = dynamics.simulate("dynamic", "sedan", np.zeros(5), inputs, 0.01, blend_speed_mps=0.0)
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------
# §2 Ackermann


@pytest.mark.parametrize("vehicle", ["compact", "sedan", "suv", "light_truck"])
def test_ackermann_inner_wheel_steers_more(vehicle):
    p = carpool.load_vehicle(vehicle)
    lw, l = p["track_width_m"], L_of(p)
    for radius in [5.0, 20.0, 100.0]:
        outer, inner = dynamics.ackermann(vehicle, radius)
        assert inner > outer > 0
        assert outer == pytest.approx(l / (radius + lw / 2), rel=1e-14)
        assert inner == pytest.approx(l / (radius - lw / 2), rel=1e-14)


@pytest.mark.parametrize("radius", [50.0, 200.0, 1000.0])
def test_ackermann_difference_for_large_radius(radius):
    lw = SEDAN["track_width_m"]
    outer, inner = dynamics.ackermann("sedan", radius)
    delta = L / radius
    # Exact: δi − δo = L·lw/(R² − lw²/4); relative deviation lw²/(4R²) ≤ 2.4e-4 here.
    assert inner - outer == pytest.approx(delta**2 * lw / L, rel=lw**2 / (4 * radius**2) * 1.01)
    assert inner - outer == pytest.approx(delta**2 * lw / L, rel=3e-4)


# ---------------------------------------------------------------------------
# Presets


def test_vehicles_lists_the_presets():
    assert sorted(carpool.vehicles()) == ["compact", "light_truck", "sedan", "suv"]
    assert carpool.vehicles is dynamics.vehicles or carpool.vehicles() == dynamics.vehicles()


@pytest.mark.parametrize("name", ["compact", "sedan", "suv", "light_truck"])
def test_load_vehicle_round_trips(name, tmp_path):
    p = carpool.load_vehicle(name)
    assert tuple(p) == dynamics.VEHICLE_KEYS
    assert all(isinstance(v, float) for v in p.values())
    # The dict is accepted wherever the name is, with the same result.
    inputs = const_inputs(50, 10.0, 0.05)
    np.testing.assert_array_equal(
        dynamics.simulate("dynamic", p, np.zeros(5), inputs, 0.02),
        dynamics.simulate("dynamic", name, np.zeros(5), inputs, 0.02),
    )
    # dict → TOML file → dict.
    f = tmp_path / f"my_{name}.toml"
    f.write_text("".join(f"{k} = {v!r}\n" for k, v in p.items()))
    assert carpool.load_vehicle(str(f)) == p
    assert carpool.load_vehicle(f) == p  # os.PathLike too
    # The built-in equals the file in configs/.
    assert carpool.load_vehicle(str(REPO / "configs" / "vehicles" / f"{name}.toml")) == p


def test_preset_file_with_an_unknown_key_names_file_and_key(tmp_path):
    f = tmp_path / "typo.toml"
    f.write_text((REPO / "configs/vehicles/sedan.toml").read_text() + "\nwheel_base_m = 2.7\n")
    with pytest.raises(carpool.ConfigError, match=r"typo\.toml") as info:
        carpool.load_vehicle(str(f))
    assert "wheel_base_m" in str(info.value) and "2.7" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_preset_file_with_a_negative_mass_names_file_key_and_value(tmp_path):
    f = tmp_path / "neg.toml"
    text = (REPO / "configs/vehicles/sedan.toml").read_text()
    assert "mass_kg = 1573.0" in text
    f.write_text(text.replace("mass_kg = 1573.0", "mass_kg = -1573.0"))
    with pytest.raises(carpool.ConfigError, match=r"neg\.toml: .*`mass_kg` = -1573"):
        carpool.load_vehicle(str(f))
    with pytest.raises(carpool.ConfigError, match=r"neg\.toml: .*`mass_kg` = -1573"):
        dynamics.simulate("kinematic", str(f), np.zeros(3), const_inputs(1, 1.0, 0.0, 0.0), 0.1)


def test_unknown_preset_name():
    with pytest.raises(carpool.ConfigError, match=r"unknown vehicle preset `limo`.*compact, sedan, suv, light_truck"):
        carpool.load_vehicle("limo")


# ---------------------------------------------------------------------------
# Array conversion


def test_any_numeric_array_is_accepted_and_layout_does_not_matter():
    inputs = np.column_stack([np.linspace(5, 15, 40), 0.1 * np.sin(np.arange(40) / 5)])
    ref = dynamics.simulate("dynamic", "sedan", np.zeros(5), inputs, 0.05)
    fortran = np.asfortranarray(inputs)
    assert not fortran.flags.c_contiguous
    np.testing.assert_array_equal(dynamics.simulate("dynamic", "sedan", np.zeros(5), fortran, 0.05), ref)
    strided = np.zeros((40, 4))
    strided[:, ::2] = inputs
    np.testing.assert_array_equal(dynamics.simulate("dynamic", "sedan", np.zeros(5), strided[:, ::2], 0.05), ref)
    np.testing.assert_array_equal(dynamics.simulate("dynamic", "sedan", [0, 0, 0, 0, 0], inputs.tolist(), 0.05), ref)
    f32 = inputs.astype(np.float32)
    np.testing.assert_array_equal(
        dynamics.simulate("dynamic", "sedan", np.zeros(5, np.float32), f32, 0.05),
        dynamics.simulate("dynamic", "sedan", np.zeros(5), f32.astype(np.float64), 0.05),
    )
    ints = np.array([[10, 0]] * 5, dtype=np.int32)
    out = dynamics.simulate("dynamic", "sedan", np.zeros(5, np.int64), ints, 0.1)
    assert out.dtype == np.float64 and out[-1, 0] == pytest.approx(5.0)
    assert dynamics.simulate("dynamic", "sedan", np.zeros(5), np.zeros((0, 2)), 0.1).shape == (1, 5)


# ---------------------------------------------------------------------------
# Errors: every validation error, its class and its message

X5 = np.zeros(5)
U2 = const_inputs(5, 10.0, 0.0)


def _vehicle(**changes):
    d = dict(SEDAN)
    for k, v in changes.items():
        if v is _DROP:
            del d[k]
        else:
            d[k] = v
    return d


_DROP = object()
_NAN = float("nan")


def _with(array: np.ndarray, index: tuple, value: float) -> np.ndarray:
    a = array.copy()
    a[index] = value
    return a


ERROR_CASES = [
    # (id, callable, class, builtin, message regex)
    ("unknown model", lambda: dynamics.simulate("bicycle", "sedan", X5, U2, 0.1),
     carpool.ConfigError, ValueError, r"unknown model `bicycle`; expected one of: kinematic, dynamic, linear"),
    ("unknown integrator", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, 0.1, "rk45"),
     carpool.ConfigError, ValueError, r"unknown integrator `rk45`; expected one of: euler, rk4"),
    ("zero dt", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, 0.0),
     carpool.ConfigError, ValueError, r"`dt_s` = 0: must be a finite number > 0"),
    ("negative dt", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, -0.01),
     carpool.ConfigError, ValueError, r"`dt_s` = -0\.01"),
    ("nan dt", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, _NAN),
     carpool.ConfigError, ValueError, r"`dt_s` = NaN"),
    ("zero substeps", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, 0.1, "rk4", 0),
     carpool.ConfigError, ValueError, r"`substeps` = 0"),
    ("negative substeps", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, 0.1, "rk4", -3),
     carpool.ConfigError, ValueError, r"`substeps` = -3"),
    ("negative blend", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, 0.1, blend_speed_mps=-1.0),
     carpool.ConfigError, ValueError, r"`blend_speed_mps` = -1"),
    ("x0 shape", lambda: dynamics.simulate("dynamic", "sedan", np.zeros(3), U2, 0.1),
     carpool.InputError, ValueError, r"`x0` must have shape \(5,\) for the dynamic model .*got \(3,\)"),
    ("x0 2-D", lambda: dynamics.simulate("kinematic", "sedan", np.zeros((1, 3)), const_inputs(2, 1, 0, 0), 0.1),
     carpool.InputError, ValueError, r"`x0` must have shape \(3,\) .*got \(1, 3\)"),
    ("inputs columns", lambda: dynamics.simulate("dynamic", "sedan", X5, np.zeros((10, 3)), 0.1),
     carpool.InputError, ValueError, r"`inputs` must have shape \(T, 2\) .*vx_mps, delta_rad.*got \(10, 3\)"),
    ("inputs 1-D", lambda: dynamics.simulate("kinematic", "sedan", np.zeros(3), np.zeros(3), 0.1),
     carpool.InputError, ValueError, r"`inputs` must have shape \(T, 3\) .*got \(3,\)"),
    ("ragged inputs", lambda: dynamics.simulate("dynamic", "sedan", X5, [[1.0, 0.0], [1.0]], 0.1),
     carpool.InputError, ValueError, r"`inputs` could not be converted to an array"),
    ("nan in x0", lambda: dynamics.simulate("dynamic", "sedan", _with(X5, (3,), _NAN), U2, 0.1),
     carpool.InputError, ValueError, r"`x0`\[0, 3\] = NaN: not finite"),
    ("nan in inputs", lambda: dynamics.simulate("dynamic", "sedan", X5, _with(U2, (4, 1), _NAN), 0.1),
     carpool.InputError, ValueError, r"`inputs`\[4, 1\] = NaN: not finite"),
    ("inf in inputs", lambda: dynamics.simulate("kinematic", "sedan", np.zeros(3), _with(const_inputs(3, 1, 0, 0), (2, 0), np.inf), 0.1),
     carpool.InputError, ValueError, r"`inputs`\[2, 0\] = inf: not finite"),
    ("linear vx = 0", lambda: dynamics.simulate("linear", "sedan", X5, _with(U2, (2, 0), 0.0), 0.1),
     carpool.InputError, ValueError, r"`inputs`\[2, 0\] = 0: must be > 0"),
    ("dynamic vx = 0, blend off", lambda: dynamics.simulate("dynamic", "sedan", X5, _with(U2, (1, 0), 0.0), 0.1, blend_speed_mps=0.0),
     carpool.InputError, ValueError, r"`inputs`\[1, 0\] = 0: must be > 0"),
    ("dynamic vx < 0", lambda: dynamics.simulate("dynamic", "sedan", X5, _with(U2, (0, 0), -2.5), 0.1),
     carpool.InputError, ValueError, r"`inputs`\[0, 0\] = -2\.5: must be >= 0"),
    ("string dtype", lambda: dynamics.simulate("dynamic", "sedan", X5, np.array([["10", "0"]]), 0.1),
     carpool.InputTypeError, TypeError, r"`inputs` must be a float or integer array, got dtype <U2"),
    ("complex dtype", lambda: dynamics.simulate("dynamic", "sedan", X5.astype(complex), U2, 0.1),
     carpool.InputTypeError, TypeError, r"`x0` must be a float or integer array, got dtype complex128"),
    ("bool dtype", lambda: dynamics.simulate("dynamic", "sedan", X5.astype(bool), U2, 0.1),
     carpool.InputTypeError, TypeError, r"`x0` must be a float or integer array, got dtype bool"),
    ("dt as str", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, "0.1"),
     carpool.InputTypeError, TypeError, r"`dt_s` must be a number, got '0\.1' \(type str\)"),
    ("model as int", lambda: dynamics.simulate(3, "sedan", X5, U2, 0.1),
     carpool.InputTypeError, TypeError, r"`model` must be a str, got 3 \(type int\)"),
    ("substeps as float", lambda: dynamics.simulate("dynamic", "sedan", X5, U2, 0.1, "rk4", 2.5),
     carpool.InputTypeError, TypeError, r"`substeps` must be an integer, got 2\.5"),
    ("vehicle as int", lambda: dynamics.simulate("dynamic", 7, X5, U2, 0.1),
     carpool.InputTypeError, TypeError, r"`vehicle` must be a preset name, .* got 7 \(type int\)"),
    ("vehicle unknown key", lambda: dynamics.simulate("dynamic", _vehicle(wheelbase_m=2.7), X5, U2, 0.1),
     carpool.ConfigError, ValueError, r"unknown vehicle key 'wheelbase_m'; valid keys: mass_kg, yaw_inertia_kgm2, lf_m"),
    ("vehicle missing key", lambda: dynamics.simulate("dynamic", _vehicle(lf_m=_DROP), X5, U2, 0.1),
     carpool.ConfigError, ValueError, r"missing vehicle key `lf_m`"),
    ("vehicle non-number", lambda: dynamics.simulate("dynamic", _vehicle(mass_kg="heavy"), X5, U2, 0.1),
     carpool.InputTypeError, TypeError, r"`vehicle\[\"mass_kg\"\]` must be a number, got 'heavy' \(type str\)"),
    ("vehicle bool", lambda: dynamics.simulate("dynamic", _vehicle(lr_m=True), X5, U2, 0.1),
     carpool.InputTypeError, TypeError, r"`vehicle\[\"lr_m\"\]` must be a number, got True"),
    ("vehicle negative mass", lambda: dynamics.simulate("dynamic", _vehicle(mass_kg=-1500.0), X5, U2, 0.1),
     carpool.ConfigError, ValueError, r"`mass_kg` = -1500: must be a finite number > 0"),
    ("vehicle zero lf", lambda: dynamics.linearize(_vehicle(lf_m=0.0), 10.0),
     carpool.ConfigError, ValueError, r"`lf_m` = 0: must be a finite number > 0"),
    ("vehicle nan stiffness", lambda: dynamics.ackermann(_vehicle(c_alpha_rear_n_per_rad=_NAN), 10.0),
     carpool.ConfigError, ValueError, r"`c_alpha_rear_n_per_rad` = NaN"),
    ("max steer too big", lambda: dynamics.simulate("dynamic", _vehicle(max_steer_rad=1.6), X5, U2, 0.1),
     carpool.ConfigError, ValueError, r"`max_steer_rad` = 1\.6: must be below π/2"),
    ("linearize vx = 0", lambda: dynamics.linearize("sedan", 0.0),
     carpool.InputError, ValueError, r"`vx_mps` = 0: must be a finite number > 0"),
    ("linearize vx < 0", lambda: dynamics.linearize("sedan", -4.0),
     carpool.InputError, ValueError, r"`vx_mps` = -4"),
    ("linearize vx str", lambda: dynamics.linearize("sedan", "fast"),
     carpool.InputTypeError, TypeError, r"`vx_mps` must be a number, got 'fast'"),
    ("ackermann radius", lambda: dynamics.ackermann("sedan", 0.5),
     carpool.InputError, ValueError, r"`radius_m` = 0\.5: must be finite and larger than half the track width"),
    ("ackermann radius inf", lambda: dynamics.ackermann("sedan", math.inf),
     carpool.InputError, ValueError, r"`radius_m` = inf"),
    ("load_vehicle int", lambda: carpool.load_vehicle(3),
     carpool.InputTypeError, TypeError, r"`name_or_path` must be a str or path, got 3"),
    ("derivative vx < 0", lambda: dynamics.derivative("dynamic", "sedan", X5, [-1.0, 0.0]),
     carpool.InputError, ValueError, r"`input`\[0, 0\] = -1: must be >= 0"),
    ("derivative state shape", lambda: dynamics.derivative("linear", "sedan", np.zeros(4), [1.0, 0.0]),
     carpool.InputError, ValueError, r"`state` must have shape \(5,\) .*got \(4,\)"),
]


@pytest.mark.parametrize(("call", "cls", "builtin", "pattern"), [c[1:] for c in ERROR_CASES], ids=[c[0] for c in ERROR_CASES])
def test_validation_errors(call, cls, builtin, pattern):
    with pytest.raises(cls, match=pattern) as info:
        call()
    assert isinstance(info.value, carpool.CarpoolError)
    assert isinstance(info.value, builtin)
    assert type(info.value) is cls


def test_exception_tree():
    assert issubclass(carpool.CarpoolError, Exception)
    for cls, builtin in [
        (carpool.ConfigError, ValueError),
        (carpool.InputError, ValueError),
        (carpool.InputTypeError, TypeError),
        (carpool.ClosedError, RuntimeError),
        (carpool.InternalError, RuntimeError),
    ]:
        assert cls.__mro__[1:3] == (carpool.CarpoolError, builtin)
        assert cls.__module__ == "carpool._core"
        assert cls.__doc__
    assert carpool.errors.ConfigError is _core.ConfigError is carpool.ConfigError
    # pytest.raises(ValueError) catches carpool's ValueErrors.
    with pytest.raises(ValueError):
        dynamics.linearize("sedan", 0.0)
    with pytest.raises(TypeError):
        dynamics.linearize("sedan", None)


def test_a_rust_panic_becomes_internal_error():
    with pytest.raises(carpool.InternalError, match=r"deliberate panic from _panic_for_tests") as info:
        _core._panic_for_tests()
    assert isinstance(info.value, RuntimeError)
    assert isinstance(info.value, carpool.CarpoolError)
    assert type(info.value).__name__ != "PanicException"
    # The module is still usable afterwards.
    assert dynamics.linearize("sedan", 10.0)[0].shape == (2, 2)


def test_version():
    assert carpool.__version__ == _core.__version__
    assert carpool.__version__.count(".") == 2
