"""The paper's per-joint model forms (nmpc_arm.sysid.decoupled): recovered ground truth on plants built in
those forms, and on the gravity-loaded grub the static behaviour the form is meant to capture."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _joint_sim import LENGTH_M, MASS_KG
from scipy.optimize import brentq

from nmpc_arm.control.two_state import linear_impedance
from nmpc_arm.errors import ParameterError
from nmpc_arm.params import grub
from nmpc_arm.sysid.decoupled import (
    excite_per_joint,
    fit_joint_form,
    identify_per_joint,
    static_rest_error_deg,
    without_gravity,
)

SECONDS = 6.0   # short, noise-free excitations (the 'ideal' plant: the model class itself)
EVALS = 300     # refinement budget: least squares is already close on noise-free data
FIELDS = ("gamma0_nm_per_kpa", "gamma1_nm_per_kpa", "k_stiff_nm_per_rad", "k_stiff_quad_nm_per_rad3",
          "kd_nms_per_rad", "alpha_per_s", "beta_per_s")


@pytest.fixture(scope="module")
def gravity_grub_result():
    truth = grub()
    return truth, identify_per_joint(truth, excite_per_joint(truth, SECONDS, plant="ideal"), max_evaluations=EVALS)


def test_decoupled_fit_recovers_a_plant_in_the_papers_own_form_within_1pct():
    """On a grub without gravity (eq. 2 exactly: I q̈ + kd q̇ = τ), the decoupled form's estimates are
    the plant's own parameters, pressure model included."""
    truth = without_gravity(grub())
    result = identify_per_joint(truth, excite_per_joint(truth, SECONDS, plant="ideal"), max_evaluations=EVALS)
    got, want = result.decoupled.joints[0], truth.joints[0]
    for name in FIELDS:
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=0.01), name
    assert result.decoupled.gravity_m_s2 == (0.0, 0.0, 0.0)


def test_impedance_fit_recovers_a_linear_impedance_plant_within_1pct():
    """On a plant that is the linear impedance model (k2 = 0, γ0 = γ1, no gravity), its fit returns γ,
    k0 and kd."""
    truth = linear_impedance(without_gravity(grub()))
    log = excite_per_joint(truth, SECONDS, plant="ideal")[0]
    fit = fit_joint_form(truth, log, 0, "impedance", max_evaluations=EVALS)
    want = truth.joints[0]
    for name, value in zip(fit.names, fit.theta_refined, strict=True):
        attr = "gamma0_nm_per_kpa" if name == "gamma_nm_per_kpa" else name
        assert value == pytest.approx(getattr(want, attr), rel=0.01), name


def test_static_rest_error_matches_the_grub_equilibrium_by_hand():
    """static_rest_error_deg against the grub's static balance solved here (rod mass and length from
    the preset's description, not Pinocchio): the no-gravity model's holding pressures give
    k_s(θ)θ = k_s(q)q + m g (L/2) sin q on the true grub."""
    truth = grub()
    j = truth.joints[0]
    goal = math.radians(30.0)
    q_rest = brentq(lambda q: j.stiffness_nm_per_rad(goal) * goal - j.stiffness_nm_per_rad(q) * q
                    - MASS_KG * 9.81 * LENGTH_M / 2 * math.sin(q), 0.0, 1.0, xtol=1e-14)
    got = static_rest_error_deg(without_gravity(truth), truth, 0, goal)
    assert got == pytest.approx(math.degrees(q_rest - goal), abs=1e-9)
    assert got < -1.0   # the gravity the model leaves out: the four-state's offset of issue 11


def test_decoupled_fit_on_the_gravity_loaded_grub_rests_within_0p2_deg(gravity_grub_result):
    """Fitted on the real (gravity-loaded) grub, the no-gravity decoupled model absorbs gravity: its own
    holding pressures keep the true grub within 0.2° of ±30° and 60° (the preset's values without
    gravity leave it 1.7° short, previous test)."""
    truth, result = gravity_grub_result
    assert result.decoupled.gravity_m_s2 == (0.0, 0.0, 0.0)
    for goal_deg in (-30.0, 30.0, 60.0):
        assert abs(static_rest_error_deg(result.decoupled, truth, 0, math.radians(goal_deg))) < 0.2, goal_deg
    # gravity m g L/2 ≈ 0.43 N·m/rad is absorbed into the linear stiffness
    k0 = result.decoupled.joints[0].k_stiff_nm_per_rad
    assert k0 == pytest.approx(truth.joints[0].k_stiff_nm_per_rad + MASS_KG * 9.81 * LENGTH_M / 2, rel=0.01)


def test_impedance_form_is_linear_and_single_gain(gravity_grub_result):
    _, result = gravity_grub_result
    j = result.impedance.joints[0]
    assert j.k_stiff_quad_nm_per_rad3 == 0.0 and j.gamma0_nm_per_kpa == j.gamma1_nm_per_kpa
    assert result.impedance.name == "grub_identified_impedance"
    assert result.decoupled.name == "grub_identified_decoupled"


def test_bad_form_and_joint_raise():
    truth = grub()
    log = excite_per_joint(truth, 2.0, plant="ideal")[0]
    with pytest.raises(ParameterError, match="form"):
        fit_joint_form(truth, log, 0, "lumped")
    with pytest.raises(ParameterError, match="joint_index"):
        fit_joint_form(truth, log, 3, "decoupled")
    with pytest.raises(ParameterError, match="logs"):
        identify_per_joint(truth, {})


def test_per_joint_experiments_excite_one_joint_each():
    """On the arm, each experiment moves its own joint; the others' commands stay at p_min."""
    from nmpc_arm.params import king_louie_arm

    arm = king_louie_arm()
    logs = excite_per_joint(arm, 1.0, plant="ideal")
    assert sorted(logs) == list(arm.actuated_indices)
    for k, i in enumerate(arm.actuated_indices):
        pd = logs[i].pd_kpa
        others = np.delete(pd, [2 * k, 2 * k + 1], axis=1)
        assert np.all(others == 0.0) and np.ptp(pd[:, 2 * k:2 * k + 2]) > 5.0


def test_a_held_bench_gain_stays_and_the_other_parameters_are_recovered_within_1pct():
    """fixed=('gamma0_nm_per_kpa',) (a bench γ0, `nmpc-arm sysid --model-form decoupled --fix`): on the
    grub in the paper's own form (no gravity) γ0 is the preset's exactly and γ1, k0, k2, kd are the plant's
    within 1 %; on a linear-impedance plant the impedance form's single γ is held at γ0 and k0, kd are
    recovered. An unknown name is refused, naming it."""
    truth = without_gravity(grub())
    fixed = {"grub": ("gamma0_nm_per_kpa",)}
    result = identify_per_joint(truth, excite_per_joint(truth, SECONDS, plant="ideal"), max_evaluations=EVALS,
                                fixed=fixed)
    got, want = result.decoupled.joints[0], truth.joints[0]
    assert got.gamma0_nm_per_kpa == want.gamma0_nm_per_kpa
    for name in FIELDS[1:5]:
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=0.01), name
    lin = linear_impedance(truth)
    fit = fit_joint_form(lin, excite_per_joint(lin, SECONDS, plant="ideal")[0], 0, "impedance",
                         max_evaluations=EVALS, fixed=fixed["grub"])
    assert fit.value("gamma_nm_per_kpa") == lin.joints[0].gamma0_nm_per_kpa
    assert fit.value("k_stiff_nm_per_rad") == pytest.approx(lin.joints[0].k_stiff_nm_per_rad, rel=0.01)
    assert fit.value("kd_nms_per_rad") == pytest.approx(lin.joints[0].kd_nms_per_rad, rel=0.01)
    with pytest.raises(ParameterError, match="fixed"):
        identify_per_joint(truth, excite_per_joint(truth, 1.0, plant="ideal"), fixed={"grub": ("gamma",)})
