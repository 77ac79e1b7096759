"""CasADi RNEA/ABA against Pinocchio, and the whole-arm model against analytic facts."""

from __future__ import annotations

import math
from importlib.metadata import PackageNotFoundError, distribution

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import brentq

from nmpc_arm.dynamics import ArmDynamics, casadi_aba, casadi_rnea, joint_linear_model
from nmpc_arm.errors import ParameterError
from nmpc_arm.kinematics import with_payload
from nmpc_arm.params import grub, king_louie_arm

TOL = 1e-9


def _robot(urdf: str) -> pin.Model:
    try:
        import example_robot_data

        return example_robot_data.load(urdf.split("/")[0].split("_")[0]).model
    except ImportError:
        pass
    try:
        base = distribution("example-robot-data").locate_file("cmeel.prefix/share/example-robot-data/robots")
    except PackageNotFoundError:
        pytest.fail("example-robot-data (a test dependency, pyproject [test]) is not installed")
    return pin.buildModelFromUrdf(str(base / urdf))


def _ur5() -> pin.Model:
    return _robot("ur_description/urdf/ur5_robot.urdf")


def _panda_arm() -> pin.Model:
    full = _robot("panda_description/urdf/panda.urdf")
    fingers = [full.getJointId(n) for n in full.names if "finger" in n]
    return pin.buildReducedModel(full, fingers, pin.neutral(full))


def _unaligned_with_armature() -> pin.Model:
    pin.seed(3)
    m = pin.Model()
    parent = 0
    joints = [pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8])), pin.JointModelRX(),
              pin.JointModelRY(), pin.JointModelRevoluteUnaligned(np.array([0.48, -0.6, 0.64]))]
    for k, jm in enumerate(joints):
        parent = m.addJoint(parent, jm, pin.SE3.Random(), f"j{k}")
        m.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
    m.armature = np.array([0.1, 0.0, 0.2, 0.05])
    return m


def _arm_true_hardware() -> pin.Model:
    """The hardware plant's true arm: hips, bends and DH errors (dense joint placements)."""
    from nmpc_arm.actuator import default_hardware
    from nmpc_arm.actuator.structure import build_true_model

    params = king_louie_arm()
    hw = default_hardware(params)
    return build_true_model(params, hw.base_sway, hw.link_compliance, hw.kinematic_errors).model


MODELS = {
    "king_louie_arm": lambda: king_louie_arm().build_model(),
    "grub": lambda: grub().build_model(),
    "ur5": _ur5,
    "panda_arm": _panda_arm,
    "unaligned_armature": _unaligned_with_armature,
    "arm_true_hardware": _arm_true_hardware,
}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_rnea_and_aba_match_pinocchio(name):
    model = MODELS[name]()
    data = model.createData()
    rnea, aba, aba_sym = casadi_rnea(model), casadi_aba(model), casadi_aba(model, symmetric=True)
    assert aba_sym.n_instructions() < aba.n_instructions() or model.nv == 1  # (no parent to carry to)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, model.nq)
        v, a, tau = rng.normal(size=(3, model.nv)) * 2.0
        tau_ref = pin.rnea(model, data, q, v, a)
        np.testing.assert_allclose(np.asarray(rnea(q, v, a)).ravel(), tau_ref, rtol=0, atol=TOL)
        qdd_ref = pin.aba(model, data, q, v, tau)
        for fn in (aba, aba_sym):
            np.testing.assert_allclose(np.asarray(fn(q, v, tau)).ravel(), qdd_ref, rtol=0,
                                       atol=TOL * max(1.0, np.abs(qdd_ref).max()))


def test_non_revolute_joint_is_rejected_by_name():
    full = _robot("panda_description/urdf/panda.urdf")
    with pytest.raises(ParameterError, match="panda_finger_joint1"):
        casadi_rnea(full)


def test_linearisation_matches_central_differences():
    dyn = ArmDynamics(king_louie_arm())
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-0.5, 0.5, dyn.n), rng.normal(size=dyn.n), rng.uniform(10, 100, dyn.nu)])
    u = rng.uniform(0, 117, dyn.nu)
    A, B = dyn.linearize(x, u)
    h = 1e-6
    f = dyn.xdot
    A_fd = np.column_stack([(f(x + h * e, u) - f(x - h * e, u)) / (2 * h) for e in np.eye(dyn.nx)])
    B_fd = np.column_stack([(f(x, u + h * e) - f(x, u - h * e)) / (2 * h) for e in np.eye(dyn.nu)])
    scale = np.abs(A).max()
    np.testing.assert_allclose(A, A_fd, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(B, B_fd, rtol=0, atol=1e-6)


def test_implicit_and_explicit_forms_agree():
    dyn = ArmDynamics(king_louie_arm(), payload_kg=0.3)
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(-0.5, 0.5, dyn.n), rng.normal(size=dyn.n), rng.uniform(10, 100, dyn.nu)])
    u = rng.uniform(0, 117, dyn.nu)
    a = dyn.xdot(x, u)[dyn.n:2 * dyn.n]
    np.testing.assert_allclose(np.asarray(dyn.f_implicit(x, a, u)).ravel(), 0.0, atol=1e-9)


def test_payload_on_grub_adds_m_g_l_sin_q():
    params, m_kg = grub(), 0.4
    length = params.dh[0].a
    plain, loaded = ArmDynamics(params), ArmDynamics(params, payload_kg=m_kg)
    for q in (-1.0, 0.3, 0.9):
        diff = loaded.gravity_torque(np.array([q])) - plain.gravity_torque(np.array([q]))
        np.testing.assert_allclose(diff, [m_kg * 9.81 * length * math.sin(q)], rtol=0, atol=1e-12)


def test_payload_on_arm_adds_lever_cross_weight():
    params, m_kg = king_louie_arm(), 0.5
    model = params.build_model()
    plain, loaded = ArmDynamics(params), ArmDynamics(params, payload_kg=m_kg)
    q = np.array([0.1, 0.7, 0.4, -0.3, 1.1, 0.5])
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    r_ee = data.oMf[model.getFrameId("ee")].translation
    weight = m_kg * np.asarray(params.gravity_m_s2)
    expected = []
    for i in range(1, model.njoints):  # every joint here rotates about its local z axis
        axis, origin = data.oMi[i].rotation[:, 2], data.oMi[i].translation
        expected.append(-axis @ np.cross(r_ee - origin, weight))  # torque needed to hold the weight
    diff = loaded.gravity_torque(q) - plain.gravity_torque(q)
    np.testing.assert_allclose(diff, expected, rtol=0, atol=1e-12)
    assert with_payload(model, 0.0).nbodies == model.nbodies  # a plain copy; one assertion of structure
    with pytest.raises(ParameterError, match="mass_kg"):
        with_payload(model, -1.0)


def test_grub_static_equilibrium_is_a_zero_of_f():
    params = grub()
    j, body = params.joints[0], params.links[0]
    length, mass = params.dh[0].a, body.mass_kg
    p0, p1 = 90.0, 20.0

    def balance(q):
        return j.gamma0_nm_per_kpa * p0 - j.gamma1_nm_per_kpa * p1 - j.stiffness_nm_per_rad(q) * q \
            - mass * 9.81 * 0.5 * length * math.sin(q)

    q_star = brentq(balance, 0.0, 1.5, xtol=1e-14)
    dyn = ArmDynamics(params)
    x_star = np.array([q_star, 0.0, p0, p1])
    u_star = np.array([p0, p1]) * j.alpha_per_s / j.beta_per_s
    np.testing.assert_allclose(dyn.xdot(x_star, u_star), 0.0, atol=1e-10)
    nudged = x_star + np.array([0.01, 0, 0, 0])
    assert abs(dyn.xdot(nudged, u_star)[1]) > 1e-3  # and f is not zero everywhere


def test_grub_linearisation_equals_paper_joint_model_with_gravity_stiffness():
    params = grub()
    j, body = params.joints[0], params.links[0]
    length, mass, radius = params.dh[0].a, body.mass_kg, 0.06
    inertia = mass * (3 * radius**2 + length**2) / 12.0 + mass * (0.5 * length) ** 2  # rod about its end
    A_paper, B_paper = joint_linear_model(j, inertia, 0.0, k_extra_nm_per_rad=mass * 9.81 * 0.5 * length)
    A, B = ArmDynamics(params).linearize(np.zeros(4), np.zeros(2))
    perm = [1, 0, 2, 3]  # ArmDynamics [q, v, P0, P1]  vs  paper [q̇, q, P0, P1]
    np.testing.assert_allclose(A[np.ix_(perm, perm)], A_paper, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B[perm], B_paper, rtol=1e-12, atol=1e-12)
