"""The 'hardware' plant profile (nmpc_arm.actuator.HardwarePlant) against independently known values,
and the 'ideal' profile against the plant as it was."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import brentq

from nmpc_arm.actuator import default_hardware
from nmpc_arm.actuator.bladder import P_ATM_ABS_KPA, BladderParams
from nmpc_arm.actuator.delay import DelayParams
from nmpc_arm.actuator.hardware_plant import HardwarePlant
from nmpc_arm.actuator.pid import PressurePidParams
from nmpc_arm.actuator.valve import ValveParams
from nmpc_arm.params import grub, king_louie_arm
from nmpc_arm.plant import Plant, PlantConfig, make_plant
from nmpc_arm.robot import SimulatedRobot

QUIET = PressurePidParams(sensor_noise_kpa=0.0)


def _grub(**joint):
    g = grub()
    return g.with_joints([replace(g.joints[0], **joint)]) if joint else g


def _hw(params, *effects, **parts):
    return replace(default_hardware(params).only(*effects), **parts)


def _plant(params, hw, backend="casadi", x0=None, seed=0):
    return make_plant(params, PlantConfig(profile="hardware", hardware=hw, backend=backend), x0=x0, seed=seed)


def test_ideal_profile_is_the_plant_as_it_was():
    params = king_louie_arm()
    a = Plant(params, seed=3)
    b = make_plant(params, PlantConfig(profile="ideal"), seed=3)
    assert type(b) is Plant and SimulatedRobot(params)._plant.__class__ is Plant
    lo, hi = a.pneumatics.pressure_limits_kpa()
    for k in range(6):
        u = lo + (0.2 + 0.1 * k) * (hi - lo)
        a.set_command(u), b.set_command(u)
        a.step(40), b.step(40)
        assert np.array_equal(a.x, b.x)
    with pytest.raises(ValueError, match="profile"):
        Plant(params, PlantConfig(profile="hardware"))


@pytest.mark.parametrize("params", [grub(), king_louie_arm()], ids=["grub", "arm"])
def test_compiled_step_equals_the_numpy_reference(params):
    hw = default_hardware(params)
    plants = [_plant(params, hw, backend, seed=5) for backend in ("pinocchio", "casadi")]
    for u in (70.0, 25.0):  # kPa on every bladder, with a 30 kPa differential on the first joint
        for p in plants:
            p.set_command(np.r_[u + 30.0, np.full(2 * params.n_actuated - 1, u)]), p.step(240)
    assert np.max(np.abs(plants[0].q)) > 1e-2  # rad: it moved
    np.testing.assert_allclose(plants[0].q_full, plants[1].q_full, rtol=0, atol=1e-11)
    np.testing.assert_allclose(plants[0].p, plants[1].p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(plants[0].opening, plants[1].opening, rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", [1.0, 1.4])
def test_closed_bladder_moved_keeps_p_v_to_the_n_constant(n):
    """Valves shut (conductance 1e-38), no leak: each bladder is a closed volume, so P_abs·V(q)^n stays
    what it was while the joint swings (isothermal n = 1: P·V). What drifts is RK4's error: 4th order,
    it drops ≥ 8x when the step is halved."""
    params = _grub()
    hw = _hw(params, "torque_gain", bladder=BladderParams(polytropic_n=n),
             valve=ValveParams(sonic_conductance_m3_per_s_pa=1e-38), pid=QUIET)
    errors = []
    for dt in (1 / 1200, 1 / 2400):
        plant = make_plant(params, PlantConfig(dt_s=dt, profile="hardware", hardware=hw),
                           x0=np.array([0.0, 0.0, 60.0, 30.0]))
        geom = plant.terms.geom

        def invariant(plant=plant, geom=geom):
            return (plant.p + P_ATM_ABS_KPA) * geom.volume_m3(np.repeat(plant.q, 2)) ** n

        start, swing, worst = invariant(), [], 0.0
        for i in range(120):  # a 1 Hz, ±10 N·m external torque swings the joint against the closed bladders
            plant.set_external_torque([10.0 * math.sin(2 * math.pi * i / 120)])
            plant.advance(1 / 120)
            swing.append(plant.q[0])
            worst = max(worst, float(np.max(np.abs(invariant() / start - 1.0))))
        errors.append(worst)
        volumes = geom.volume_m3(np.repeat(swing, 2).reshape(-1, 2))
        assert np.ptp(volumes[:, 0]) / volumes[0, 0] > 0.15  # the joint swung: the volumes changed by > 15 %
    assert errors[0] < 1e-7 and errors[1] < errors[0] / 8


def test_stiction_holds_below_break_away_and_slides_above():
    """Friction only, no fabric stiffness, no gravity, no bladder torque: an external torque below the
    break-away torque τ_s deflects the presliding spring and holds; above, the joint slides at the speed
    where damping and the Stribeck friction balance the torque: k_d·v = τ − τ_slip(v)."""
    params = replace(_grub(k_stiff_nm_per_rad=0.0, k_stiff_quad_nm_per_rad3=0.0), gravity_m_s2=(0.0, 0.0, 0.0))
    # Both bladders held at 50 kPa with 10 L of dead volume each: the joint's motion no longer pumps
    # them, so the bladder torque stays ~0
    hw = _hw(params, "friction", pid=QUIET, bladder=BladderParams(dead_volume_m3=1e-2))
    x0 = np.array([0.0, 0.0, 50.0, 50.0])
    f = hw.friction
    tau_s = f.stiction_fraction * 0.1 * 117.2  # the grub's torque scale: gamma·p_max
    tau_c, kd = f.coulomb_ratio * tau_s, params.joints[0].kd_nms_per_rad
    held = _plant(params, hw, x0=x0)
    held.set_external_torque([0.8 * tau_s])
    held.step(2400)
    # held within the presliding deflection (free, it would drift at 0.8·τ_s/k_d = 0.037 rad/s)
    assert abs(held.q[0]) <= 0.8 * f.presliding_rad * (1 + 1e-3) and abs(held.v[0]) < 1e-3 * 0.8 * tau_s / kd
    slides = _plant(params, hw, x0=x0)
    slides.set_external_torque([1.2 * tau_s])
    slides.step(2400)
    tau = 1.2 * tau_s + 0.1 * (slides.p[0] - slides.p[1])  # (+ the PID's last residue of pumping, < 1 %)
    v_ss = brentq(lambda v: kd * v - (tau - tau_c - (tau_s - tau_c) * math.exp(-(v / f.stribeck_rad_s) ** 2)),
                  1e-9, 1.0)
    assert slides.v[0] == pytest.approx(v_ss, rel=1e-4)
    assert slides.q[0] > max(2 * f.presliding_rad, 0.5 * v_ss * slides.t_s)  # it slid, well past presliding


def _pressure_trace(delay, steps=240):
    params = replace(_grub(), gravity_m_s2=(0.0, 0.0, 0.0))
    hw = default_hardware(params).without("drift", "delay")
    hw = replace(hw, pid=QUIET, delay=delay)
    plant = _plant(params, hw)
    plant.set_command(np.array([60.0, 10.0]))
    out = []
    for _ in range(steps):
        plant.step(1)
        out.append(np.r_[plant.p, plant.q])
    return np.array(out), plant


def test_delays_shift_a_step_response_by_exactly_their_length():
    """The actuation delay is outside every loop: the whole response moves by exactly its steps. The
    tube delay is inside the PID loop (it changes the response), but nothing reaches the bladder before
    tube + actuation steps."""
    ref, _ = _pressure_trace(None)
    dt = PlantConfig().dt_s
    late, plant = _pressure_trace(DelayParams(tube_s=0.0, actuation_s=12 * dt))
    assert plant.terms.actuation_steps == 12 and plant.terms.tube_steps == 0
    assert np.all(late[:12] == 0.0) and np.array_equal(late[12:], ref[:-12])
    assert not np.array_equal(ref[12:], ref[:-12])  # (the response does change over those steps)
    both, plant = _pressure_trace(DelayParams(tube_s=6 * dt, actuation_s=12 * dt))
    assert plant.terms.tube_steps == 6
    assert np.all(both[:18] == 0.0) and np.all(both[18, :2] > 0.0)


def test_hysteresis_in_the_plant_dissipates_the_maxwell_slip_work_at_any_rate():
    """The grub driven by a slow and a 5x faster sinusoidal external torque (empty bladders, no gravity).
    Along each monotonic branch of length L after one that made every element yield, the plant's
    hysteresis torque does the work Σ k_i·δ_i·(L − 2·δ_i) (elastic part returned, plastic part
    dissipated: 4·k·δ·(A − δ) per symmetric cycle), whatever the speed."""
    params = replace(_grub(), gravity_m_s2=(0.0, 0.0, 0.0))
    hw = _hw(params, "hysteresis", pid=QUIET)
    h, k0 = hw.hysteresis, params.joints[0].k_stiff_nm_per_rad
    k = [h.stiffness_fraction * w * k0 for w in h.weights]
    for period_s in (4.0, 0.8):
        plant = _plant(params, hw)
        steps = int(round(period_s / plant.config.dt_s))
        q, tau = [0.0], [0.0]
        for i in range(3 * steps):
            plant.set_external_torque([2.0 * math.sin(2 * math.pi * i / steps)])
            plant.step(1)
            q.append(plant.q[0]), tau.append(plant.hysteresis_torque()[0])
        q, tau = np.array(q), np.array(tau)
        turns = np.flatnonzero(np.diff(np.sign(np.diff(q))) != 0) + 1
        turns = turns[q[turns] != 0.0]  # (not the start at rest: the first loading is no full branch)
        branches = list(zip(turns[:-1], turns[1:], strict=True))
        assert len(branches) >= 3
        for a, b in branches:
            length = abs(q[b] - q[a])
            assert length > 2 * max(h.yield_rad)
            work = -np.sum(0.5 * (tau[a + 1:b + 1] + tau[a:b]) * np.diff(q[a:b + 1]))
            want = sum(ki * d * (length - 2 * d) for ki, d in zip(k, h.yield_rad, strict=True))
            assert work == pytest.approx(want, rel=1e-4)


def test_arm_structure_sways_the_base_and_the_markers_see_it():
    params = king_louie_arm()
    plant = _plant(params, default_hardware(params), backend="pinocchio", seed=2)
    assert plant.q_full.size == params.n_joints + 2 + 2  # hips, six joints, two bends
    rot0 = plant.mocap_rotations(("link1",))[0]
    ee0 = plant.ee_position_m()
    lo, hi = plant.pneumatics.pressure_limits_kpa()
    plant.set_command(lo + 0.7 * (hi - lo))
    plant.step(240)
    hips = plant.q_full[plant.true.hip_idx]
    assert np.all(np.isfinite(hips)) and np.max(np.abs(hips)) > 1e-4  # rad: the torso moved
    assert not np.allclose(plant.mocap_rotations(("link1",))[0], rot0)
    assert np.linalg.norm(plant.ee_position_m() - ee0) > 1e-3
    assert isinstance(plant, HardwarePlant)


def test_a_stiff_configuration_is_integrated_stably_to_the_exact_solution():
    """Shoulder abduction at 88° (inside its limit) aligns the flexion and humeral-rotation axes: their
    relative motion has almost no inertia, so its damping mode decays at |λ| ≈ 7e4 1/s, h·|λ| ≈ 61 at the
    plant step, far outside RK4's stability bound (2.785): one plain RK4 step per plant step grows it
    |R(h·λ)| ≈ 5e5 times per step (NaN within a few steps; the x10 pressure-fault run went NaN this way).
    With the valves shut each bladder is a closed volume (P_abs·V(q)^n constant), so the mechanics is a
    stiff ODE in (q, v) alone; scipy's Radau (implicit, rtol 1e-11) gives its solution, which the plant
    must follow with its RK4 substeps, chosen from the step's stiffness estimate (both backends, to 1e-12
    of each other)."""
    import pinocchio as pin
    from scipy.integrate import solve_ivp

    params = king_louie_arm()
    hw = _hw(params, valve=ValveParams(sonic_conductance_m3_per_s_pa=1e-38), pid=QUIET)
    q0 = np.radians([0.0, 10.0, 88.0, 5.0, 40.0, 10.0])
    v0 = np.array([0.0, 0.6, 0.0, -0.6, 0.2, 0.0])  # rad/s: mostly along the stiff relative motion
    p0 = np.full(2 * params.n_actuated, 40.0)
    model, data = params.model(), params.model().createData()
    kd = np.array([j.kd_nms_per_rad for j in params.joints])
    mass = pin.crba(model, data, q0)
    lam = np.max(np.abs(np.linalg.eigvals(np.linalg.solve(np.triu(mass) + np.triu(mass, 1).T, np.diag(kd)))))
    z = -lam * PlantConfig().dt_s
    assert abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) > 1e5  # plain RK4 at the plant step: unstable

    k0 = np.array([j.k_stiff_nm_per_rad for j in params.joints])
    k2 = np.array([j.k_stiff_quad_nm_per_rad3 for j in params.joints])
    act = list(params.actuated_indices)
    gam = np.array([(j.gamma0_nm_per_kpa, j.gamma1_nm_per_kpa) for j in params.actuated_joints()]).reshape(-1)
    sign = np.tile([1.0, -1.0], params.n_actuated)
    b = hw.bladder

    def volume(q):  # bladder.py's V_b(q) without the torque-gain slope (that effect is off)
        return b.dead_volume_m3 + 1e-3 * gam * (b.stroke_rad + sign * np.repeat(q[act], 2))

    pv = (p0 + P_ATM_ABS_KPA) * volume(q0) ** b.polytropic_n

    def rhs(_t, y):
        q, v = y[:6], y[6:]
        p = pv / volume(q) ** b.polytropic_n - P_ATM_ABS_KPA
        tau = -(k0 + k2 * q * q) * q - kd * v
        tau[act] += gam[0::2] * p[0::2] - gam[1::2] * p[1::2]
        return np.r_[v, pin.aba(model, data, q, v, tau)]

    t_end = 0.05
    ref = solve_ivp(rhs, (0.0, t_end), np.r_[q0, v0], method="Radau", rtol=1e-12, atol=1e-14).y[:, -1]
    for dt in (1 / 1200, 1 / 2400):  # (the substep follows the stiffness, not dt: the same accuracy)
        plant = make_plant(params, PlantConfig(dt_s=dt, profile="hardware", hardware=hw), x0=np.r_[q0, v0, p0])
        plant.advance(t_end)
        assert plant.max_substeps > 1
        # 1 µrad and 0.1 mrad/s after 50 ms in which the joints moved 0.1 rad
        assert np.max(np.abs(plant.q - ref[:6])) < 1e-6 and np.max(np.abs(plant.v - ref[6:])) < 1e-4
    assert np.max(np.abs(ref[:6] - q0)) > 0.1
    plants = [_plant(params, hw, backend, x0=np.r_[q0, v0, p0]) for backend in ("casadi", "pinocchio")]
    for p in plants:
        p.step(12)
    np.testing.assert_allclose(plants[0].x, plants[1].x, rtol=0, atol=1e-12)


def test_stepping_in_blocks_equals_stepping_one_step_at_a_time():
    """step(n) runs BLOCK_STEPS plant steps per compiled call with the inputs of those steps staged in
    advance (delayed commands, PID noise, torque noise, drift updates): the same numbers, bit for bit, as
    n calls of step(1), across command changes, drift updates and an odd remainder."""
    params = king_louie_arm()
    config = PlantConfig(profile="hardware", torque_noise_nm=0.01)
    plants = [make_plant(params, config, seed=4) for _ in range(2)]
    lo, hi = plants[0].pneumatics.pressure_limits_kpa()
    for k, n in enumerate((4, 9, 40, 3, 25)):
        u = lo + (0.3 + 0.1 * k) * (hi - lo)
        for p in plants:
            p.set_command(u)
        plants[0].step(n)
        for _ in range(n):
            plants[1].step(1)
        assert np.array_equal(plants[0].q_full, plants[1].q_full) and np.array_equal(plants[0].p, plants[1].p)
        assert np.array_equal(plants[0].opening, plants[1].opening)
        assert np.array_equal(plants[0].trial_scales["gamma"], plants[1].trial_scales["gamma"])
    assert plants[0].steps == 81 and np.max(np.abs(plants[0].q)) > 1e-2


@pytest.mark.parametrize("profile", ["ideal", "hardware"])
def test_float_array_commands_are_counted_against_the_limits_as_any_other_input(profile):
    """A float64 array takes set_command's fast path (inside [p_min, p_max]: nothing to count or clip);
    at the limits, within their 1e-9 kPa tolerance and beyond them it counts exactly what the same
    command given as a list (the general path) counts, and a NaN still raises naming the input."""
    from nmpc_arm.errors import NonFiniteError

    params = king_louie_arm()
    lo, hi = make_plant(params, PlantConfig(profile=profile)).pneumatics.pressure_limits_kpa()
    beyond_hi, beyond_lo = hi.copy(), lo.copy()
    beyond_hi[0] += 1.0
    beyond_lo[[1, 4]] -= 1.0
    for u, expected in ((lo, 0), (hi, 0), (hi + 1e-10, 0), (0.5 * (lo + hi), 0), (beyond_hi, 1), (beyond_lo, 2)):
        counts = []
        for given in (np.array(u, dtype=float), list(u)):
            plant = make_plant(params, PlantConfig(profile=profile))
            plant.set_command(given)
            plant.step(4)
            counts.append(plant.limit_violations)
            assert np.array_equal(plant.command_kpa, u)
        assert counts == [expected, expected]
    bad = 0.5 * (lo + hi)
    bad[3] = np.nan
    with pytest.raises(NonFiniteError, match="u_kpa"):
        make_plant(params, PlantConfig(profile=profile)).set_command(bad)


def test_a_small_locked_step_of_the_grub_closes_at_its_pids_tuned_rate():
    """kp = scale·α/G with G the bladder's filling rate per unit opening at 50 kPa, so on a small step
    (P only, no delays, no spool lag, the joint locked: the paper's force rig) the loop is
    dP/dt = −scale·α·(P − Pd): the grub's PID (profile.GRUB_PID) runs at a fifth of the arm's bandwidth
    (docs/model.md, calibration); the arm keeps the default tuning."""
    from nmpc_arm.actuator.figures import _locked

    assert default_hardware(king_louie_arm()).pid == PressurePidParams()
    params = grub()
    hw = default_hardware(params).only()
    assert hw.pid.bandwidth_scale == 0.2
    hw = replace(hw, pid=replace(hw.pid, integral_per_s=0.0, sensor_noise_kpa=0.0),
                 valve=replace(hw.valve, spool_tau_s=0.0))
    plant = _plant(_locked(params), hw, x0=np.array([0.0, 0.0, 50.0, 50.0]))
    plant.set_command(np.array([51.0, 50.0]))
    dt, steps = plant.config.dt_s, 360
    e = []
    for _ in range(steps):
        plant.step(1)
        e.append(51.0 - plant.p[0])
    rate = -np.polyfit(dt * np.arange(1, steps + 1), np.log(np.array(e)), 1)[0]
    assert rate == pytest.approx(0.2 * params.joints[0].alpha_per_s, rel=0.03)
