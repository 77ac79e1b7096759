"""`nmpc-arm sysid`: excite the simulated plant open loop, identify the joint and pressure parameters,
write the identified TOML, a report (markdown + PNG) and the results JSON."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common

    p = sub.add_parser("sysid", help="identify joint and pressure parameters from open-loop experiments")
    add_common(p, params_default="grub")
    p.add_argument("--noise", choices=("default", "off"), default="default",
                   help="sensor noise on angles (0.2 deg) and pressures (0.5 kPa), or none [%(default)s]")
    p.add_argument("--seconds", type=float, default=None,
                   help="experiment length [s] (default 40 for one joint, 60 for the arm)")
    p.add_argument("--plant", choices=("plant", "ideal"), default="plant",
                   help="nmpc_arm.plant (PID pressure loop) or the ideal first-order model [%(default)s]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..params import resolve_params, save_params
    from ..results import write_results
    from ..sysid import NOISE_OFF, SensorNoise, excite_and_log, identify
    from ..sysid.report import write_report

    truth = resolve_params(args.params)
    seconds = args.seconds if args.seconds is not None else (40.0 if truth.n_actuated == 1 else 60.0)
    if not seconds > 0:
        raise ParameterError("--seconds", seconds, "> 0", "nmpc-arm sysid")
    noise = SensorNoise() if args.noise == "default" else NOISE_OFF
    log = excite_and_log(truth, seconds, noise=noise, seed=args.seed, plant=args.plant)
    result = identify(truth, log)
    out = Path(args.out) if args.out else None
    payload = {"seconds": seconds, "noise": args.noise, "plant": args.plant, **result.to_dict(truth)}
    if out is not None:
        payload["params_file"] = str(save_params(result.identified, out / f"{truth.name}_identified.toml"))
        payload["report"] = str(write_report(result, log, out, truth=truth,
                                             title=f"System identification: {truth.name}",
                                             notes=f"Plant: {args.plant}; sensor noise: {args.noise}; "
                                                   f"seed {args.seed}."))
    doc = write_results(args.json, payload, args.params, args.seed)
    worst = doc["max_rel_error_pct"]
    print(f"{truth.name}: {len(result.joints)} joints identified; largest relative error "
          f"{worst:.3g} %" + (f"; wrote {out}" if out else ""))
    return 0
