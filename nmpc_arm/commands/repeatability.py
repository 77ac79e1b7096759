"""`nmpc-arm repeatability`: zero pose → poses 1–3, repeated trials, ISO 9283 RP (paper Table 2)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common
    from ..experiments.setup import add_experiment_args

    p = sub.add_parser("repeatability", help="arm: ISO 9283 pose repeatability RP and accuracy per pose")
    add_common(p)
    add_experiment_args(p, ("four-state",), several=False)
    p.add_argument("--trials", type=int, default=None, help="trials per pose (default 3, --full 10)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..experiments import plots, report
    from ..experiments.repeatability import RepeatabilityConfig, run_repeatability
    from ..experiments.setup import resolve_run
    from ..results import write_results

    true_params, model, desc = resolve_run(args)
    config = RepeatabilityConfig.full(args.controller) if args.full else RepeatabilityConfig(args.controller)
    config = dataclasses.replace(config, oracle=args.oracle)
    if args.trials is not None:
        if args.trials < 2:
            raise ParameterError("trials", args.trials, ">= 2 (RP needs a sample std)", "repeatability")
        config = dataclasses.replace(config, trials=args.trials)
    payload, _ = run_repeatability(config, true_params, model, args.seed)
    payload["model"] = desc
    print(report.repeatability_table([payload]))
    if args.out:
        plots.plot_repeatability({config.controller: payload}, Path(args.out) / "repeatability.png")
    write_results(args.json, payload, args.params, args.seed)
    return 0
