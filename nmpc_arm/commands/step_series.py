"""`nmpc-arm step-series`: the grub's 30° step series (paper Table 1, Fig. 8)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

DEFAULT = ("two-state", "four-state", "nmpc")


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common
    from ..experiments.setup import add_experiment_args

    p = sub.add_parser("step-series", help="grub 30° step series: rise, settling, overshoot (Table 1)")
    add_common(p, params_default="grub")
    add_experiment_args(p, DEFAULT)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..experiments import plots, report
    from ..experiments.setup import resolve_run
    from ..experiments.step_series import StepSeriesConfig, run_step_series
    from ..results import write_results

    true_params, model, desc = resolve_run(args)
    names = tuple(args.controller or DEFAULT)
    config = StepSeriesConfig.full(names) if args.full else StepSeriesConfig(controllers=names)
    config = dataclasses.replace(config, oracle=args.oracle)
    payload, logs = run_step_series(config, true_params, model, args.seed)
    payload["model"] = desc
    print(report.step_series_table(payload))
    if args.out:
        plots.plot_step_series(logs, Path(args.out) / "step_series.png")
    write_results(args.json, payload, args.params, args.seed)
    return 0
