"""`nmpc-arm compare`: decoupled four-state MPC vs coupled NMPC, one table side by side (make demo)."""

from __future__ import annotations

import argparse
import time

from . import add_experiment_parser, experiment_config


def register(sub: argparse._SubParsersAction) -> None:
    p = add_experiment_parser(sub, "compare", "decoupled vs coupled MPC on every experiment, one table", run)
    p.add_argument("--decoupled", default="four-state", help="decoupled controller [%(default)s]")
    p.add_argument("--coupled", default="nmpc-rti", help="coupled controller [%(default)s]")


def run(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..experiments.compare import CompareConfig, run_compare
    from ..experiments.setup import CONTROLLER_NAMES, progress, resolve_run
    from ..results import write_results

    for key in ("decoupled", "coupled"):
        if getattr(args, key) not in CONTROLLER_NAMES:
            raise ParameterError(key, getattr(args, key), f"one of {CONTROLLER_NAMES}", "nmpc-arm compare")
    start = time.perf_counter()
    true_params, model, desc = resolve_run(args)
    config = experiment_config(args, CompareConfig, args.decoupled, args.coupled)
    payload, table = run_compare(config, true_params, model, args.seed, args.out)
    payload["model"] = desc
    payload["wall_time_s"] = time.perf_counter() - start
    print(table)
    progress(f"compare: {payload['wall_time_s']:.0f} s wall time")
    write_results(args.json, payload, args.params, args.seed)
    return 0
