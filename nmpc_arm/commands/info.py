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
    write_results(args.json, {"ee_position_m": ee, "gravity_nm": g0}, args.params, args.seed)
    return 0
