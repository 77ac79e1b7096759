"""`nmpc-arm pick-place`: carry an unknown payload from pose 2 to pose 1 (paper's pick-and-place)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common
    from ..experiments.setup import add_experiment_args

    p = sub.add_parser("pick-place", help="arm: pick-and-place with a payload the controller does not know")
    add_common(p)
    add_experiment_args(p, ("four-state",), several=False)
    p.add_argument("--payload-kg", type=float, default=None, help="nominal payload [kg] (default 0.2)")
    p.add_argument("--trials", type=int, default=None, help="trials of the nominal payload (default 3, --full 10)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..experiments import plots, report
    from ..experiments.pick_place import PickPlaceConfig, run_pick_place
    from ..experiments.setup import resolve_run
    from ..results import write_results

    true_params, model, desc = resolve_run(args)
    config = PickPlaceConfig.full(args.controller) if args.full else PickPlaceConfig(args.controller)
    changes = {"oracle": args.oracle}
    if args.payload_kg is not None:
        changes["payload_kg"] = args.payload_kg
    if args.trials is not None:
        changes["trials"] = args.trials
    config = dataclasses.replace(config, **changes)
    payload, logs = run_pick_place(config, true_params, model, args.seed)
    payload["model"] = desc
    print(report.pick_place_table([payload]))
    if args.out and logs:
        plots.plot_pick_place({config.controller: logs[0]}, true_params, payload["pick_point_m"],
                              payload["place_point_m"], config.bucket_radius_cm, Path(args.out) / "pick_place.png")
    write_results(args.json, payload, args.params, args.seed)
    return 0
