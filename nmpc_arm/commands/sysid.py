"""`nmpc-arm sysid`: excite the simulated arm open loop, identify the joint and pressure parameters,
write the identified TOML, a report (markdown + PNG) and the results JSON."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common, positive_int

    p = sub.add_parser("sysid", help="identify joint and pressure parameters from open-loop experiments")
    add_common(p, params_default="grub")
    p.add_argument("--noise", choices=("default", "off"), default="default",
                   help="'runner': the simulated sensors' default noise (pressure 0.3 kPa, mocap 0.2 deg and 1 %% "
                        "dropouts, accelerometers 0.05 m/s^2) or none; 'plant'/'ideal': Gaussian 0.2 deg on "
                        "angles and 0.5 kPa on pressures, or none [%(default)s]")
    p.add_argument("--seconds", type=float, default=None,
                   help="experiment length [s] (default 40 for one joint, 60 for the arm; with --model-form "
                        "decoupled: per joint, default 40 for one joint, 24 per joint for the arm)")
    p.add_argument("--model-form", choices=("coupled", "decoupled"), default="coupled",
                   help="'coupled': the whole-arm model, gravity known and separate (<name>_identified.toml); "
                        "'decoupled': the paper's per-joint forms, each joint excited alone with the others held, "
                        "gravity and coupling absorbed (<name>_identified_decoupled.toml for the four-state MPC, "
                        "<name>_identified_impedance.toml for the two-state MPC) [%(default)s]")
    p.add_argument("--plant", choices=("runner", "plant", "ideal"), default="runner",
                   help="'runner': the closed-loop runner with the simulated sensors, fitted on commands, measured "
                        "pressures and sensor angles; 'plant': nmpc_arm.plant driven directly; 'ideal': the "
                        "first-order model [%(default)s]")
    p.add_argument("--profile", choices=("ideal", "hardware"), default="ideal",
                   help="'runner'/'plant': the simulated robot identified, 'hardware' (the hardware plant profile: "
                        "physical pneumatics, fabric, drift, delays, structure; the controllers' model form will not "
                        "fit it exactly) or 'ideal' (the plant the model form describes) [%(default)s]")
    p.add_argument("--angles", choices=("raw", "estimate"), default="raw",
                   help="'runner' only: angles from the raw sensor streams (per-sample mocap fits; accelerometer "
                        "smoother) or the in-loop estimator's filtered estimate [%(default)s]")
    p.add_argument("--fix", action="append", default=None, metavar="NAME",
                   help="hold this joint parameter of every actuated joint at the preset's value (repeatable), "
                        "e.g. gamma0_nm_per_kpa, measured on a bench (the paper's blocked-torque rig, Fig. 5(a)): it "
                        "fixes the common scale that the motion barely shows (the grub's; the hardware arm's "
                        "per-joint forms). With --model-form decoupled a held gamma0 or gamma1 holds the impedance "
                        "form's single gamma (docs/sysid.md) [none]")
    p.add_argument("--seeds", type=positive_int, default=1,
                   help="repeat the experiment and identification with seeds --seed .. --seed+N-1 (excitation, "
                        "sensor noise, plant drift) and report each parameter's mean, std, min and max over them; "
                        "the parameter file, figures and estimates table are those of --seed [%(default)s]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..actuator.profile import with_profile
    from ..errors import ParameterError
    from ..files import safe_filename
    from ..params import resolve_params, save_params
    from ..results import write_results
    from ..sensors import default_sensor_config
    from ..sysid import NOISE_OFF, SensorNoise, excite_and_log, identify, seed_spread, sensors_without_noise
    from ..sysid.report import write_report

    truth = with_profile(resolve_params(args.params), args.profile if args.plant != "ideal" else "ideal")
    per_joint = args.model_form == "decoupled"
    default_s = 40.0 if truth.n_actuated == 1 else (24.0 if per_joint else 60.0)
    seconds = args.seconds if args.seconds is not None else default_s
    if not seconds > 0:
        raise ParameterError("--seconds", seconds, "> 0", "nmpc-arm sysid")
    if args.plant == "runner":
        sensors = default_sensor_config(truth)
        sensors = sensors if args.noise == "default" else sensors_without_noise(sensors)
        kw = {"plant": "runner", "sensors": sensors, "angles": args.angles}
    else:
        kw = {"plant": args.plant, "noise": SensorNoise() if args.noise == "default" else NOISE_OFF}
    fixed = {j.name: tuple(args.fix) for j in truth.actuated_joints()} if args.fix else None
    if per_joint:
        if args.seeds > 1:
            raise ParameterError("--seeds", args.seeds, "1 with --model-form decoupled (spread: coupled form only)",
                                 "nmpc-arm sysid")
        return _run_per_joint(args, truth, seconds, kw, fixed)
    log = excite_and_log(truth, seconds, seed=args.seed, **kw)
    result = identify(truth, log, fixed=fixed)
    out = Path(args.out) if args.out else None
    payload = {"seconds": seconds, "noise": args.noise, "plant": args.plant, "profile": args.profile,
               "fixed": list(args.fix or ()),
               **result.to_dict(truth)}
    spread = None
    if args.seeds > 1:
        per_seed = [(args.seed, result.to_dict(truth))]
        for seed in range(args.seed + 1, args.seed + args.seeds):
            run = identify(truth, excite_and_log(truth, seconds, seed=seed, **kw), fixed=fixed)
            per_seed.append((seed, run.to_dict(truth)))
        spread = seed_spread([d["estimates"] for _, d in per_seed])
        payload["seeds"] = {"seeds": [s for s, _ in per_seed], "spread": spread,
                            "runs": [{"seed": s, "max_rel_error_pct": d["max_rel_error_pct"], "joints": d["joints"],
                                      "pressures": d["pressures"]} for s, d in per_seed]}
    if args.plant == "runner":
        payload["angles"] = args.angles
    if out is not None:
        params_file = out / f"{safe_filename(truth.name)}_identified.toml"
        payload["params_file"] = str(save_params(result.identified, params_file))
        angles = f"; angles: {args.angles}" if args.plant == "runner" else ""
        payload["report"] = str(write_report(result, log, out, truth=truth,
                                             title=f"System identification: {truth.name}",
                                             notes=f"Plant: {args.plant} ({args.profile} profile); sensor noise: "
                                                   f"{args.noise}{angles}; seed {args.seed}.", spread=spread))
    doc = write_results(args.json, payload, args.params, args.seed)
    worst = doc["max_rel_error_pct"]
    over = "" if spread is None else (f" (over {args.seeds} seeds: "
                                      f"{max(r['max_abs_rel_error_pct'] for r in spread if r['truth']):.3g} %)")
    print(f"{truth.name}: {len(result.joints)} joints identified; largest relative error "
          f"{worst:.3g} %{over}" + (f"; wrote {out}" if out else ""))
    return 0


def _run_per_joint(args: argparse.Namespace, truth, seconds: float, kw: dict, fixed: dict | None) -> int:
    """--model-form decoupled: one experiment per joint, both per-joint forms, their TOML files."""
    from ..files import safe_filename
    from ..params import save_params
    from ..results import write_results
    from ..sysid.decoupled import PER_JOINT_FORMS, excite_per_joint, identify_per_joint
    from ..sysid.report import write_per_joint_report

    logs = excite_per_joint(truth, seconds, seed=args.seed, **kw)
    result = identify_per_joint(truth, logs, fixed=fixed)
    payload = {"model_form": "decoupled", "seconds_per_joint": seconds, "noise": args.noise, "plant": args.plant,
               "profile": args.profile, "fixed": list(args.fix or ()), **result.to_dict(truth)}
    out = Path(args.out) if args.out else None
    if out is not None:
        payload["params_files"] = {
            form: str(save_params(result.params(form), out / f"{safe_filename(result.params(form).name)}.toml"))
            for form in PER_JOINT_FORMS}
        payload["report"] = str(write_per_joint_report(result, logs, out, truth=truth,
                                                       title=f"System identification, per-joint forms: {truth.name}",
                                                       notes=f"Plant: {args.plant} ({args.profile} profile); "
                                                             f"sensor noise: {args.noise}; "
                                                             f"{seconds:g} s per joint; seed {args.seed}."))
    write_results(args.json, payload, args.params, args.seed)
    worst = {form: max(abs(e) for errs in joints.values() for e in errs)
             for form, joints in payload["static_rest_error_deg"].items()}
    print(f"{truth.name}: {len(logs)} joints identified per joint; largest static rest error on the true arm "
          + ", ".join(f"{form} {w:.3g} deg" for form, w in worst.items()) + (f"; wrote {out}" if out else ""))
    return 0
