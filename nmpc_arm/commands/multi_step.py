"""`nmpc-arm multi-step`: every actuated joint of the arm stepped at once (paper Fig. 9)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

DEFAULT = ("four-state", "nmpc-rti")


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common
    from ..experiments.setup import add_experiment_args

    p = sub.add_parser("multi-step", help="arm: all actuated joints stepped at once, per-joint figures (Fig. 9)")
    add_common(p)
    add_experiment_args(p, DEFAULT)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..experiments import plots, report
    from ..experiments.multi_step import MultiStepConfig, run_multi_step
    from ..experiments.setup import resolve_run
    from ..results import write_results

    true_params, model, desc = resolve_run(args)
    names = tuple(args.controller or DEFAULT)
    config = MultiStepConfig.full(names) if args.full else MultiStepConfig(controllers=names)
    config = dataclasses.replace(config, oracle=args.oracle)
    payload, logs = run_multi_step(config, true_params, model, args.seed)
    payload["model"] = desc
    print(report.multi_step_table(payload))
    if args.out:
        plots.plot_multi_step(logs, Path(args.out) / "multi_step.png")
    write_results(args.json, payload, args.params, args.seed)
    return 0
