"""Plant: statics against brentq, energy against pinocchio, payload, pressure loop, integrator, bad input."""

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from nmpc_arm.errors import NonFiniteError, ParameterError, ShapeError
from nmpc_arm.params import SUPPLY_KPA, grub, king_louie_arm
from nmpc_arm.plant import Plant, PlantConfig
from nmpc_arm.pressure_loop import PressureLoopConfig

G = 9.81
L_GRUB, M_GRUB = 0.35, 0.25  # grub link length [m] and mass [kg] (preset; COM at L/2)


def _with(params, **changes):
    return params.with_joints([dataclasses.replace(j, **changes) for j in params.joints])


def _x0(params, q=None, p=None):
    n, nb = params.n_joints, 2 * params.n_actuated
    x = np.zeros(2 * n + nb)
    if q is not None:
        x[:n] = q
    if p is not None:
        x[2 * n :] = p
    return x


def test_grub_static_equilibrium_matches_brentq():
    # Lighter damping than the preset so 2 s settle to machine precision (poles ≈ -16, -33 1/s).
    params = _with(grub(), kd_nms_per_rad=0.5)
    j = params.joints[0]
    p0, p1 = 60.0, 20.0
    plant = Plant(params, x0=_x0(params, p=[p0, p1]))
    plant.advance(2.0)

    def residual(q):
        return (
            j.gamma0_nm_per_kpa * p0
            - j.gamma1_nm_per_kpa * p1
            - (j.stiffness_nm_per_rad(q) * q + M_GRUB * G * (L_GRUB / 2) * math.sin(q))
        )

    q_star = brentq(residual, -1.5, 1.5, xtol=1e-14)
    assert plant.p == pytest.approx([p0, p1], abs=1e-9)  # the loop holds the pressures it started at
    assert plant.q[0] == pytest.approx(q_star, abs=1e-7)
    assert abs(plant.v[0]) < 1e-6


def _energy(params, model, q, v):
    data = model.createData()
    k0 = np.array([j.k_stiff_nm_per_rad for j in params.joints])
    k2 = np.array([j.k_stiff_quad_nm_per_rad3 for j in params.joints])
    ke = pin.computeKineticEnergy(model, data, q, v)
    pe = pin.computePotentialEnergy(model, data, q)
    return ke + pe + float(np.sum(0.5 * k0 * q**2 + 0.25 * k2 * q**4)), ke


def test_arm_energy_conserved_without_damping_and_pressure():
    params = _with(king_louie_arm(), kd_nms_per_rad=0.0)
    plant = Plant(params, x0=_x0(params, q=np.radians([10, 30, 20, 15, 40, 20])))
    model = params.build_model()
    e0, _ = _energy(params, model, plant.q, plant.v)
    drift, ke_max = 0.0, 0.0
    for _ in range(300):  # 1 s
        plant.step(4)
        e, ke = _energy(params, model, plant.q, plant.v)
        drift, ke_max = max(drift, abs(e - e0)), max(ke_max, ke)
    assert ke_max > 1.0  # the arm really swings [J]
    assert drift < 1e-6 * ke_max  # RK4 at 1.2 kHz: measured 4e-8 J


def test_arm_energy_decreases_monotonically_with_damping():
    params = king_louie_arm()
    plant = Plant(params, x0=_x0(params, q=np.radians([10, 30, 20, 15, 40, 20])))
    model = params.build_model()
    energies = []
    for _ in range(150):
        plant.step(4)
        energies.append(_energy(params, model, plant.q, plant.v)[0])
    steps = np.diff(energies)
    assert np.all(steps <= 1e-9)
    assert energies[-1] < energies[0] - 0.1  # it really dissipates [J]


def test_payload_adds_point_mass_gravity_torque():
    params = grub()
    plant = Plant(params)
    q = np.array([0.6])
    before = plant.gravity_torque(q)
    assert before[0] == pytest.approx(M_GRUB * G * L_GRUB / 2 * math.sin(0.6), rel=1e-12)
    plant.attach_payload(0.3)
    assert plant.gravity_torque(q)[0] - before[0] == pytest.approx(0.3 * G * L_GRUB * math.sin(0.6), rel=1e-12)
    plant.release_payload()
    assert plant.gravity_torque(q)[0] == pytest.approx(before[0], rel=1e-14)


def test_payload_shifts_static_equilibrium():
    params = _with(grub(), kd_nms_per_rad=0.5)
    j, m_pay = params.joints[0], 0.2
    plant = Plant(params, x0=_x0(params, p=[70.0, 10.0]))
    plant.attach_payload(m_pay)
    plant.advance(3.0)

    def residual(q):
        grav = (M_GRUB * L_GRUB / 2 + m_pay * L_GRUB) * G * math.sin(q)
        return 0.1 * 70.0 - 0.1 * 10.0 - j.stiffness_nm_per_rad(q) * q - grav

    assert plant.q[0] == pytest.approx(brentq(residual, -1.5, 1.5, xtol=1e-14), abs=1e-7)
    assert plant.payload_kg == m_pay


def _pressure_trace(params, x0, command, steps):
    plant = Plant(params, x0=x0)
    plant.set_command(command)
    out = np.empty((steps, 2 * params.n_actuated))
    for k in range(steps):
        plant.step()
        out[k] = plant.p
    return plant, out


def test_small_pressure_step_is_first_order_with_time_constant_one_over_alpha():
    params = grub()
    alpha = params.joints[0].alpha_per_s
    plant, p = _pressure_trace(params, _x0(params, p=[50.0, 50.0]), [55.0, 50.0], 360)
    t = np.arange(1, 361) * plant.config.dt_s
    expected = 50.0 + 5.0 * (1.0 - np.exp(-alpha * t))
    assert np.max(np.abs(p[:, 0] - expected)) < 0.01 * 5.0  # within 1 % of the step (measured 0.2 %)
    assert np.max(np.abs(p[:, 1] - 50.0)) < 1e-9


def test_large_pressure_step_is_rate_limited_by_the_valve():
    params = grub()
    cfg = PressureLoopConfig()
    alpha = params.joints[0].alpha_per_s
    plant, p = _pressure_trace(params, None, [117.2, 0.0], 600)
    dt = plant.config.dt_s
    t = np.arange(1, 601) * dt

    # While saturated (fully open to the supply) the bladder follows the orifice law alone.
    def f(dp):
        return dp / math.sqrt(abs(dp) + cfg.laminar_kpa)

    k = cfg.max_rate_kpa_per_s / f(SUPPLY_KPA)
    sat = solve_ivp(
        lambda _t, y: [k * f(SUPPLY_KPA - y[0]) - cfg.leak_per_s * y[0]],
        (0, t[-1]),
        [0.0],
        t_eval=t,
        rtol=1e-10,
        atol=1e-10,
    )
    n_sat = int(0.03 / dt)  # first 30 ms: saturated (first-order would ask 15·117 = 1758 kPa/s)
    assert np.max(np.abs(p[:n_sat, 0] - sat.y[0, :n_sat])) < 1e-3
    first_order = 117.2 * (1.0 - math.exp(-1.0))
    i_tau = int(round(1.0 / alpha / dt)) - 1
    assert p[i_tau, 0] < 0.8 * first_order  # lags the linear model (measured 53.9 vs 74.1 kPa)
    assert p[-1, 0] == pytest.approx(117.2, abs=0.5)  # and still arrives (0.5 s; measured 117.10)


def test_rk4_step_halving_and_stiff_wrist_eigenvalue():
    params = king_louie_arm()
    q0 = np.radians([5, 20, 10, -15, 30, 25])
    x0 = _x0(params, q=q0, p=np.full(10, 40.0))
    coarse = Plant(params, x0=x0)
    fine = Plant(params, PlantConfig(dt_s=coarse.config.dt_s / 2), x0=x0)
    coarse.advance(0.5)
    fine.advance(0.5)
    assert np.max(np.abs(coarse.q - q0)) > 0.05  # it moved [rad]
    assert np.max(np.abs(coarse.q - fine.q)) < 1e-7
    # Linearisation of the mechanics at q0 by central differences of the plant's own acceleration.
    n, eps = params.n_joints, 1e-6
    jac = np.zeros((2 * n, 2 * n))
    jac[:n, n:] = np.eye(n)
    for i in range(2 * n):
        cols = []
        for sgn in (1, -1):
            xp = x0.copy()
            xp[i] += sgn * eps
            cols.append(Plant(params, x0=xp).acceleration())
        jac[n:, i] = (cols[0] - cols[1]) / (2 * eps)
    lam = np.max(np.abs(np.linalg.eigvals(jac)))
    assert lam > 300.0  # stiff: the wrist's damping mode (≈ 650 1/s coupled; k_d/I alone ≈ 380)
    assert lam * coarse.config.dt_s < 2.785 / 4  # well inside RK4's real-axis stability bound


def test_out_of_limit_commands_are_counted_and_clipped_to_the_supply():
    params = grub()
    plant = Plant(params)
    plant.set_command([250.0, -20.0])
    assert plant.limit_violations == 2
    plant.advance(1.0)
    assert plant.p[0] <= SUPPLY_KPA + 1e-9 and plant.p[0] > 150.0
    assert plant.p[1] == pytest.approx(0.0, abs=1e-9)


def test_bad_input_raises():
    params = grub()
    plant = Plant(params)
    with pytest.raises(NonFiniteError, match="u_kpa"):
        plant.set_command([np.nan, 10.0])
    with pytest.raises(NonFiniteError):
        plant.set_command([np.inf, 10.0])
    with pytest.raises(ShapeError, match=r"\(3,\)"):
        plant.set_command([1.0, 2.0, 3.0])
    with pytest.raises(ShapeError):
        Plant(params, x0=np.zeros(5))
    with pytest.raises(ParameterError, match="dt_s"):
        PlantConfig(dt_s=1.0 / 300.0)
    with pytest.raises(ParameterError, match="mass_kg"):
        plant.set_payload(-0.1)
    with pytest.raises(ParameterError, match="max_rate"):
        PressureLoopConfig(max_rate_kpa_per_s=0.0)
    assert np.all(np.isfinite(plant.x))  # a rejected command leaves the state untouched


def test_same_seed_same_run_bit_for_bit():
    params = king_louie_arm()
    cfg = PlantConfig(torque_noise_nm=0.05)
    runs = []
    for seed in (7, 7, 8):
        plant = Plant(params, cfg, seed=seed)
        plant.set_command(np.full(10, 30.0))
        plant.advance(0.2)
        runs.append(plant.x)
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@pytest.mark.parametrize("preset", ["grub", "king_louie_arm"])
def test_casadi_backend_matches_the_pinocchio_reference(preset):
    """The compiled CasADi step (ABA written from the same Pinocchio model) reproduces the pinocchio.aba
    reference step to 1e-12 over random commands, a payload change and disturbance noise."""
    from nmpc_arm.params import preset as get_preset

    params = get_preset(preset)
    ref = Plant(params, PlantConfig(backend="pinocchio", torque_noise_nm=0.01), seed=5)
    fast = Plant(params, PlantConfig(backend="casadi", torque_noise_nm=0.01), seed=5)
    rng = np.random.default_rng(1)
    for k in range(120):
        if k % 20 == 0:
            u = rng.uniform(0.0, 117.2, 2 * params.n_actuated)
        if k == 60:
            ref.set_payload(0.3)
            fast.set_payload(0.3)
        ref.set_command(u)
        fast.set_command(u)
        ref.step(4)
        fast.step(4)
    assert np.abs(ref.x - fast.x).max() < 1e-12
    assert np.abs(ref.loop.opening - fast.loop.opening).max() < 1e-12


def test_unknown_backend_is_rejected():
    with pytest.raises(ParameterError, match="backend"):
        PlantConfig(backend="mujoco")
