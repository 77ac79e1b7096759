"""`nmpc-arm info`: the arm's model summary and a check of the CasADi dynamics against Pinocchio."""

from __future__ import annotations

import argparse
import math

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common

    p = sub.add_parser("info", help="print the arm model summary and a dynamics self-check")
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import pinocchio as pin

    from ..kinematics import ee_position
    from ..params import resolve_params
    from ..results import write_results

    params = resolve_params(args.params)
    model = params.build_model()
    data = model.createData()
    q0 = np.zeros(model.nq)
    print(f"{params.name}: {params.n_joints} joints ({params.n_actuated} actuated), "
          f"mass {sum(i.mass for i in model.inertias):.3f} kg")
    print(f"{'joint':<20}{'actuated':>9}{'limits [deg]':>18}{'M_ii(0) [kg m2]':>17}")
    M = pin.crba(model, data, q0)
    for i, j in enumerate(params.joints):
        lim = f"{math.degrees(j.q_min_rad):.0f}..{math.degrees(j.q_max_rad):.0f}"
        print(f"{j.name:<20}{str(j.actuated):>9}{lim:>18}{M[i, i]:>17.5f}")
    ee = ee_position(model, q0)
    print(f"end effector at q=0: {np.round(ee, 4).tolist()} m")
    g0 = pin.computeGeneralizedGravity(model, data, q0)
    print(f"gravity torque at q=0: {np.round(g0, 4).tolist()} N m")
    # Self-check: the CasADi dynamics the controllers use against Pinocchio, at random states.
    from ..dynamics import casadi_aba, casadi_rnea

    aba, rnea = casadi_aba(model), casadi_rnea(model)
    rng = np.random.default_rng(args.seed)
    lo, hi = params.q_limits_rad
    err_aba = err_rnea = 0.0
    for _ in range(20):
        q, v, x = rng.uniform(lo, hi), rng.normal(0.0, 1.0, model.nv), rng.normal(0.0, 1.0, model.nv)
        d_aba = np.asarray(aba(q, v, x)).ravel() - pin.aba(model, data, q, v, x)
        d_rnea = np.asarray(rnea(q, v, x)).ravel() - pin.rnea(model, data, q, v, x)
        err_aba, err_rnea = max(err_aba, float(np.abs(d_aba).max())), max(err_rnea, float(np.abs(d_rnea).max()))
    ok = err_aba < 1e-9 and err_rnea < 1e-9
    print(f"CasADi vs Pinocchio at 20 random states: ABA {err_aba:.1e} rad/s2, RNEA {err_rnea:.1e} N m "
          f"-> {'ok' if ok else 'MISMATCH'}")
    write_results(args.json, {"ee_position_m": ee, "gravity_nm": g0, "aba_max_error": err_aba,
                              "rnea_max_error": err_rnea, "dynamics_check_ok": ok}, args.params, args.seed)
    if not ok:
        return 1
    return 0
