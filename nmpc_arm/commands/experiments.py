"""The experiment and benchmark subcommands of `nmpc-arm`, each a thin layer over nmpc_arm.experiments:
`compare`, `step-series`, `multi-step`, `repeatability`, `pick-place`, `robustness`, `bench`, `bench-rti`.

Each parses its options into the experiment's config, runs it, prints the table and writes --json and
the --out plots; experiments/<name>.py at the top level runs the same as a script.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from ..cli import non_negative_int, positive_int
from ._common import (
    add_experiment_parser,
    add_model_arg,
    add_plant_arg,
    experiment_config,
    finish_experiment,
    resolve_run,
)
from .workers import executor_config

STEP_SERIES_DEFAULT = ("two-state", "four-state", "nmpc")
MULTI_STEP_DEFAULT = ("four-state", "nmpc-rti")


def register(sub: argparse._SubParsersAction) -> None:
    """Every experiment and benchmark subcommand, in the order `--help` lists them."""
    for add in (_register_compare, _register_step_series, _register_multi_step, _register_repeatability,
                _register_pick_place, _register_robustness, _register_bench, _register_bench_rti):
        add(sub)


# --------------------------------------------------------------------------- compare (make demo)

def _register_compare(sub: argparse._SubParsersAction) -> None:
    from ..control.registry import controller_names
    from ..experiments.compare import DEFAULT_CONTROLLERS

    p = add_experiment_parser(sub, "compare", "decoupled vs coupled MPC (and with disturbance observers) on every "
                              "experiment, one table", _run_compare)
    p.add_argument("--controllers", nargs="+", choices=controller_names(), default=None, metavar="NAME",
                   help=f"controllers to compare, one column each [{' '.join(DEFAULT_CONTROLLERS)}]")
    p.add_argument("--decoupled", default=None,
                   help="the decoupled controller of the results' 'decoupled' key; alone (without "
                        "--controllers) it compares just it and --coupled [first decoupled one; four-state]")
    p.add_argument("--coupled", default=None,
                   help="the coupled controller of the results' 'coupled' key; alone (without --controllers) "
                        "it compares just it and --decoupled [nmpc-rti-do when compared, else the first coupled one; "
                        "nmpc-rti-do]")
    p.add_argument("--repeatability-protocol", choices=("independent", "continuous", "both"), default="independent",
                   help="repeatability trials: a fresh run each ('independent'), the paper's one run per pose to "
                        "the pose and back ('continuous'), or both [%(default)s]")


def controller_columns(args: argparse.Namespace) -> tuple[str, ...]:
    """The compared controllers: --controllers (with --decoupled/--coupled put first if missing), else
    (--decoupled, --coupled) when either is given (defaults four-state, registry.DEFAULT_COUPLED), else the
    demo's four."""
    from ..experiments.compare import DEFAULT_CONTROLLERS

    picked = [n for n in (args.decoupled, args.coupled) if n is not None]
    if args.controllers:
        return tuple(dict.fromkeys([*(n for n in picked if n not in args.controllers), *args.controllers]))
    if picked:
        from ..control.registry import DEFAULT_COUPLED

        return (args.decoupled or "four-state", args.coupled or DEFAULT_COUPLED)
    return DEFAULT_CONTROLLERS


def _run_compare(args: argparse.Namespace) -> int:
    from ..console import progress
    from ..control.registry import controller_names
    from ..errors import ParameterError
    from ..experiments.compare import CompareConfig, run_compare
    from ..results import write_results

    for key in ("decoupled", "coupled"):
        value = getattr(args, key)
        if value is not None and value not in controller_names():
            raise ParameterError(key, value, f"one of {controller_names()}", "nmpc-arm compare")
    start = time.perf_counter()
    true_params, model, desc = resolve_run(args)
    config = experiment_config(args, CompareConfig, controller_columns(args), args.decoupled, args.coupled,
                               true_params=true_params,
                               repeatability_protocol=args.repeatability_protocol)
    payload, table = run_compare(config, true_params, model, args.seed, args.out, executor_config(args))
    payload["model"] = desc
    payload["wall_time_s"] = time.perf_counter() - start
    print(table)
    progress(f"compare: {payload['wall_time_s']:.0f} s wall time")
    doc = write_results(args.json, payload, args.params, args.seed)
    if args.out:
        from ..experiments.page import write_compare_page

        progress(f"compare: wrote {write_compare_page(doc, args.out, true_params)}")
    return 0


# --------------------------------------------------------------------------- the paper's experiments

def _register_step_series(sub: argparse._SubParsersAction) -> None:
    p = add_experiment_parser(sub, "step-series", "grub 30° step series: rise, settling, overshoot (Table 1)",
                              _run_step_series, STEP_SERIES_DEFAULT, params_default="grub")
    p.add_argument("--q-weight", type=float, default=None,
                   help="angle weight Q of the shared MPC cost [1/rad²] (default: MpcWeights' value)")
    p.add_argument("--q-weights", type=float, nargs="+", default=(), metavar="Q",
                   help="a sweep of Q: every controller with each value (an extra table)")
    p.add_argument("--alpha-scales", type=float, nargs="+", default=(), metavar="S",
                   help="a sweep of the plant's pressure-loop bandwidth: α and β scaled by each S (the controllers' "
                        "model keeps the nominal values; an extra table)")


def _run_step_series(args: argparse.Namespace) -> int:
    from ..experiments import plots, report
    from ..experiments.step_series import StepSeriesConfig, run_step_series

    true_params, model, desc = resolve_run(args)
    config = experiment_config(args, StepSeriesConfig, tuple(args.controller or STEP_SERIES_DEFAULT),
                               true_params=true_params, q_weight=args.q_weight, q_weights=tuple(args.q_weights),
                               alpha_scales=tuple(args.alpha_scales))
    payload, logs = run_step_series(config, true_params, model, args.seed, args.out, executor_config(args))
    return finish_experiment(args, payload, desc, report.step_series_report,
                             lambda out: plots.plot_step_series(logs, out / "step_series.png"))


def _register_multi_step(sub: argparse._SubParsersAction) -> None:
    add_experiment_parser(sub, "multi-step", "arm: all actuated joints stepped at once, per-joint figures (Fig. 9)",
                          _run_multi_step, MULTI_STEP_DEFAULT)


def _run_multi_step(args: argparse.Namespace) -> int:
    from ..experiments import plots, report
    from ..experiments.multi_step import MultiStepConfig, run_multi_step

    true_params, model, desc = resolve_run(args)
    config = experiment_config(args, MultiStepConfig, tuple(args.controller or MULTI_STEP_DEFAULT),
                               true_params=true_params)
    payload, logs = run_multi_step(config, true_params, model, args.seed, args.out, executor_config(args))
    return finish_experiment(args, payload, desc, report.multi_step_table,
                             lambda out: plots.plot_multi_step(logs, out / "multi_step.png"))


def _register_repeatability(sub: argparse._SubParsersAction) -> None:
    p = add_experiment_parser(sub, "repeatability", "arm: repeatability per pose (the paper's 99.8 %% radius, ISO 9283 "
                              "RP) and accuracy", _run_repeatability, ("four-state",), several=False)
    p.add_argument("--trials", type=positive_int, default=None, help="trials per pose (default 3, --full 10)")
    p.add_argument("--protocol", choices=("independent", "continuous", "both"), default="independent",
                   help="'independent': a fresh run from q = 0 per trial; 'continuous' (the paper's): one run per "
                        "pose, to the pose and back to q = 0 `trials` times; 'both' [%(default)s]")


def _run_repeatability(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..experiments import plots, report
    from ..experiments.repeatability import RepeatabilityConfig, run_repeatability

    true_params, model, desc = resolve_run(args)
    if args.trials is not None and args.trials < 2:
        raise ParameterError("trials", args.trials, ">= 2 (RP needs a sample std)", "repeatability")
    changes = {"protocol": args.protocol, **({} if args.trials is None else {"trials": args.trials})}
    config = experiment_config(args, RepeatabilityConfig, args.controller, true_params=true_params, **changes)
    payload, _ = run_repeatability(config, true_params, model, args.seed, args.out, executor_config(args))
    return finish_experiment(args, payload, desc, lambda pl: report.repeatability_table([pl]),
                             lambda out: plots.plot_repeatability({config.controller: payload},
                                                                  out / "repeatability.png"))


def _register_pick_place(sub: argparse._SubParsersAction) -> None:
    p = add_experiment_parser(sub, "pick-place", "arm: pick-and-place with a payload the controller does not know",
                              _run_pick_place, ("four-state",), several=False)
    p.add_argument("--payload-kg", type=float, default=None, help="nominal payload [kg] (default 0.2)")
    p.add_argument("--trials", type=positive_int, default=None,
                   help="trials of the nominal payload (default 3, --full 10)")


def _run_pick_place(args: argparse.Namespace) -> int:
    from ..experiments import plots, report
    from ..experiments.pick_place import PickPlaceConfig, run_pick_place

    true_params, model, desc = resolve_run(args)
    changes = {}
    if args.payload_kg is not None:
        changes["payload_kg"] = args.payload_kg
    if args.trials is not None:
        changes["trials"] = args.trials
    config = experiment_config(args, PickPlaceConfig, args.controller, true_params=true_params, **changes)
    payload, logs = run_pick_place(config, true_params, model, args.seed, args.out, executor_config(args))

    def plot(out):
        plots.plot_pick_place({config.controller: logs[0]}, true_params, payload["pick_point_m"],
                              payload["place_point_m"], config.bucket_radius_cm, out / "pick_place.png")

    return finish_experiment(args, payload, desc, lambda pl: report.pick_place_table([pl]), plot if logs else None)


# --------------------------------------------------------------------------- robustness (issue 13)

def _register_robustness(sub: argparse._SubParsersAction) -> None:
    from ..experiments.compare import DEFAULT_CONTROLLERS

    p = add_experiment_parser(sub, "robustness", "arm: every controller on a Monte-Carlo ensemble of mismatched "
                              "plants (gains, stiffness, damping, masses, delay, drift) and a delay sweep",
                              _run_robustness, DEFAULT_CONTROLLERS)
    # The ensemble's delay and drift exist only on the hardware plant: it is this experiment's default.
    p.set_defaults(plant="hardware")
    p.add_argument("--members", type=positive_int, default=None,
                   help="plants in the ensemble (default 2, --full 20)")
    p.add_argument("--hold", type=float, default=None, metavar="S",
                   help="seconds each run holds its pose (default 3, --full 5)")


def _run_robustness(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..experiments.robustness import RobustnessConfig, robustness_table, run_robustness

    true_params, model, desc = resolve_run(args)
    changes = {} if args.members is None else {"members": args.members}
    if args.hold is not None:
        if not args.hold > 0:
            raise ParameterError("hold", args.hold, "> 0 s", "nmpc-arm robustness")
        changes["hold_s"] = args.hold
    config = experiment_config(args, RobustnessConfig, *([tuple(args.controller)] if args.controller else []),
                               true_params=true_params, **changes)
    payload, _ = run_robustness(config, true_params, model, args.seed, args.out, executor_config(args))
    return finish_experiment(args, payload, desc, robustness_table)


# --------------------------------------------------------------------------- benchmarks

def _register_bench(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common
    from ..control.registry import controller_names

    p = sub.add_parser("bench", help="solve time per control step of each controller (whole arm)")
    add_common(p)
    p.add_argument("--controller", action="append", choices=controller_names(), default=None,
                   help="controller (repeat for several) [every one without an observer]")
    p.add_argument("--duration", type=float, default=2.0, help="closed-loop seconds per controller [%(default)s]")
    add_model_arg(p)
    add_plant_arg(p, default="ideal")
    p.set_defaults(func=_run_bench)


def _run_bench(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..experiments import report
    from ..experiments.bench import BenchConfig, run_bench

    if not args.duration > 0:
        raise ParameterError("duration", args.duration, "> 0 s", "nmpc-arm bench")
    true_params, model, desc = resolve_run(args)
    config = dataclasses.replace(BenchConfig(), duration_s=args.duration,
                                 controllers=tuple(args.controller) if args.controller else None)
    payload = run_bench(config, true_params, model, args.seed, args.out)
    return finish_experiment(args, payload, desc, report.bench_table)


def _register_bench_rti(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common
    from ..experiments.bench import RTI_VARIANTS, SQP_VARIANTS, RtiBenchConfig

    p = sub.add_parser("bench-rti", help="RealtimeNmpc variants interleaved step by step (timing split, latency)")
    add_common(p)
    p.add_argument("--steps", type=positive_int, default=RtiBenchConfig.steps,
                   help="control steps per variant [%(default)s]")
    p.add_argument("--warmup", type=non_negative_int, default=RtiBenchConfig.warmup,
                   help="steps left out [%(default)s]")
    p.add_argument("--variants", nargs="+", default=list(RtiBenchConfig.variants), metavar="VARIANT",
                   help=f"names from {sorted(RTI_VARIANTS) + sorted(SQP_VARIANTS)} or NAME=MODULE:CLASS, a "
                        "controller class taking (params, weights, settings) [%(default)s]")
    p.add_argument("--cache-dir", default=None, help="compiled-code cache [NMPC_ARM_CACHE or .nmpc_arm_cache/]")
    p.set_defaults(func=_run_bench_rti)


def _run_bench_rti(args: argparse.Namespace) -> int:
    from ..experiments import report
    from ..experiments.bench import RtiBenchConfig, run_rti_bench
    from ..params import resolve_params
    from ..results import write_results

    config = RtiBenchConfig(steps=args.steps, warmup=args.warmup, variants=tuple(args.variants),
                            cache_dir=args.cache_dir)
    payload = run_rti_bench(config, resolve_params(args.params))
    print(report.rti_bench_table(payload))
    write_results(args.json, payload, args.params, args.seed)
    return 0
