"""The hardware terms of nmpc_arm.actuator, each against an independently known value."""

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from nmpc_arm.actuator import EFFECTS, HardwareParams, default_hardware, hardware_from_dict, hardware_to_dict
from nmpc_arm.actuator._ops import CASADI
from nmpc_arm.actuator.bladder import P_ATM_ABS_KPA, BladderGeometry, BladderParams
from nmpc_arm.actuator.fabric import HysteresisParams, slip
from nmpc_arm.actuator.valve import ValveParams, orifice_mass_flow, spool_mass_flow
from nmpc_arm.errors import ParameterError, ParameterFileError
from nmpc_arm.params import grub, king_louie_arm, load_params, save_params

RHO0, T0 = 1.185, 293.15  # ISO 8778 reference atmosphere


def iso6358(p1_kpa, p2_kpa, c, b, t1):
    """ISO 6358 mass flow [kg/s], written here from the standard (upstream p1, downstream p2 absolute)."""
    r = p2_kpa / p1_kpa
    base = c * RHO0 * p1_kpa * 1e3 * math.sqrt(T0 / t1)
    return base if r <= b else base * math.sqrt(1.0 - ((r - b) / (1.0 - b)) ** 2)


@pytest.mark.parametrize("p2", [50.0, 100.0, 150.0])  # ratios 0.1, 0.2 (choked), 0.3 (= b)
def test_iso6358_choked_flow(p2):
    valve = ValveParams(sonic_conductance_m3_per_s_pa=4e-9, critical_ratio=0.3)
    got = orifice_mass_flow(500.0, p2, 4e-9, valve, temperature_k=310.0)
    assert got == pytest.approx(4e-9 * RHO0 * 500e3 * math.sqrt(T0 / 310.0), rel=1e-14)
    assert got == pytest.approx(iso6358(500.0, p2, 4e-9, 0.3, 310.0), rel=1e-14)


@pytest.mark.parametrize("ratio", [0.35, 0.5, 0.7, 0.9, 0.99])
def test_iso6358_subsonic_flow_and_direction(ratio):
    valve = ValveParams(critical_ratio=0.25, laminar_ratio=0.995)
    p1 = 273.725
    want = iso6358(p1, ratio * p1, 5e-9, 0.25, T0)
    assert orifice_mass_flow(p1, ratio * p1, 5e-9, valve) == pytest.approx(want, rel=1e-13)
    assert orifice_mass_flow(ratio * p1, p1, 5e-9, valve) == pytest.approx(-want, rel=1e-13)  # reversed


def test_laminar_region_is_continuous_and_vanishes_at_equal_pressures():
    valve = ValveParams(critical_ratio=0.3, laminar_ratio=0.99)
    p1 = 200.0
    at = orifice_mass_flow(p1, 0.99 * p1, 5e-9, valve)
    assert orifice_mass_flow(p1, 0.99 * p1 * (1 + 1e-12), 5e-9, valve) == pytest.approx(at, rel=1e-9)
    assert orifice_mass_flow(p1, p1, 5e-9, valve) == 0.0
    half = orifice_mass_flow(p1, 0.995 * p1, 5e-9, valve)  # linear in (1 - r) above r_lam
    assert half == pytest.approx(0.5 * at, rel=1e-12)


def test_spool_flow_from_supply_and_to_atmosphere_in_casadi_equals_numpy():
    valve = ValveParams()
    s, p = ca.SX.sym("s", 3), ca.SX.sym("p", 3)
    f = ca.Function("f", [s, p], [spool_mass_flow(s, p, valve, ops=CASADI)])
    s0, p0 = np.array([0.7, -0.4, 0.0]), np.array([40.0, 90.0, 10.0])
    c = valve.sonic_conductance_m3_per_s_pa
    want = np.array([0.7 * iso6358(172.4 + P_ATM_ABS_KPA, 40.0 + P_ATM_ABS_KPA, c, 0.3, T0),
                     -0.4 * iso6358(90.0 + P_ATM_ABS_KPA, P_ATM_ABS_KPA, c, 0.3, T0), 0.0])
    np.testing.assert_allclose(spool_mass_flow(s0, p0, valve), want, rtol=1e-13, atol=0.0)
    np.testing.assert_allclose(np.asarray(f(s0, p0)).ravel(), want, rtol=1e-13, atol=0.0)


def test_bladder_volume_gives_the_bladder_torque_by_virtual_work():
    geom = BladderGeometry.of(np.array([[0.1, 0.08]]), BladderParams(stroke_rad=2.0), slope_per_rad=0.1)
    q = np.array([0.4, 0.4])
    h = 1e-6
    dv = (geom.volume_m3(q + h) - geom.volume_m3(q - h)) / (2 * h)
    np.testing.assert_allclose(geom.dvolume_dq(q), dv, rtol=1e-8)
    # tau = P·dV/dq [Pa·m³/rad = N·m]: gamma0·(1 − c·q)·P0 and −gamma1·(1 + c·q)·P1
    np.testing.assert_allclose(1e3 * geom.dvolume_dq(q), [0.1 * (1 - 0.04), -0.08 * (1 + 0.04)], rtol=1e-12)


def _cycle(params: HysteresisParams, k0: float, amp: float, samples: int, cycles: int = 2):
    """Maxwell-slip torque along q = amp·sin over `cycles` periods sampled `samples` times per period."""
    k = [params.stiffness_fraction * w * k0 for w in params.weights]
    z = np.zeros(params.elements)
    q_prev, qs, taus = 0.0, [], []
    for q in amp * np.sin(np.linspace(0.0, 2 * np.pi * cycles, samples * cycles + 1)):
        z = slip(z, q - q_prev, np.asarray(params.yield_rad))
        q_prev = q
        qs.append(q)
        taus.append(-float(np.dot(k, z)))
    return np.array(qs), np.array(taus)


def test_hysteresis_loop_area_and_rate_independence():
    h, k0, amp = HysteresisParams(), 5.0, 0.3
    want = sum(4 * h.stiffness_fraction * w * k0 * d * (amp - d) for w, d in zip(h.weights, h.yield_rad, strict=True))
    areas = []
    for samples in (400, 4000):  # the same cycle ten times slower: same path, same loop
        q, tau = _cycle(h, k0, amp, samples)
        last = slice(len(q) // 2, None)  # the second, steady cycle
        areas.append(-np.trapezoid(tau[last], q[last]))  # the work done on the fabric per cycle [J]
    assert areas[0] == pytest.approx(want, rel=1e-3)
    assert areas[1] == pytest.approx(want, rel=1e-5)


def test_default_hardware_has_every_effect_for_the_arm_and_no_structure_for_the_grub():
    assert default_hardware(king_louie_arm()).effects_on == EFFECTS
    on = default_hardware(grub()).effects_on
    assert set(EFFECTS) - set(on) == {"base_sway", "link_compliance", "kinematic_errors"}
    assert default_hardware(grub()).only("delay").effects_on == ("delay",)
    with pytest.raises(ParameterError, match="effect"):
        HardwareParams().without("wings")


def test_hardware_table_round_trips_through_the_parameter_file(tmp_path):
    arm = replace(king_louie_arm(), hardware=default_hardware(king_louie_arm()).without("friction"))
    path = save_params(arm, tmp_path / "kl.toml")
    back = load_params(path)
    assert back == arm and back.hardware.friction is None
    assert hardware_from_dict(hardware_to_dict(arm.hardware)) == arm.hardware
    assert load_params(save_params(grub(), tmp_path / "g.toml")).hardware is None  # no table, loads as before


def test_bad_hardware_values_name_the_key(tmp_path):
    with pytest.raises(ParameterError, match="polytropic_n"):
        BladderParams(polytropic_n=1.6)
    with pytest.raises(ParameterFileError, match=r"hardware\.valve\.critical_ratio"):
        hardware_from_dict({"valve": {"critical_ratio": 2.0}}, "f.toml")
    with pytest.raises(ParameterFileError, match=r"hardware\.valve\.colour"):
        hardware_from_dict({"valve": {"colour": 1}}, "f.toml")


def test_a_bank_of_drift_processes_steps_them_bit_for_bit_as_stepping_each_in_turn():
    """OuBank (the hardware plant's drift) draws the normals of many updates at once: the values equal,
    bit for bit, stepping each OrnsteinUhlenbeck process in turn from the same generator, a process with
    sigma 0 included (it draws nothing and stays at zero), across a block boundary."""
    from nmpc_arm.actuator.drift import OrnsteinUhlenbeck, OuBank

    def procs(seed):
        rng = np.random.default_rng(seed)
        return [OrnsteinUhlenbeck(rng, 10, 0.02, 60.0, 0.01), OrnsteinUhlenbeck(rng, 3, 0.0, 1.0, 0.01),
                OrnsteinUhlenbeck(rng, 2, 0.002, 20.0, 0.01)]

    one, bank = procs(3), OuBank(procs(3), block=7)
    for _ in range(20):
        expected = np.concatenate([p.step().copy() for p in one])
        assert np.array_equal(bank.step(), expected)
    assert np.all(bank.value[10:13] == 0.0) and np.any(bank.value[:10] != one[0].value * 0.0)
