"""What the experiment subcommands share: their options (--full, --model, --oracle, --controller), the
parameters they resolve from them, the config they build, and how they finish (table, plots, JSON).

Imports stay inside the functions, so `nmpc-arm --help` loads nothing heavy.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def add_model_arg(parser: argparse.ArgumentParser) -> None:
    """--model: the parameters the controllers are built from (nmpc_arm.models.controller_models)."""
    from ..models import DEFAULT_MODEL

    parser.add_argument("--model", default=DEFAULT_MODEL,
                        help="parameters the controllers are built from: identified (each controller's own "
                             "model form), truth or a TOML path [%(default)s]")


# The experiments' default plant. Issue 12 wants the hardware profile (docs/model.md §5). Every model form of
# both arms is now identified on it (nmpc_arm/data/hardware/), but the profile is not calibrated: the grub
# misses Table 1's two-state overshoot and on the arm every controller limit-cycles at 3-5 Hz (RP 3-20x the
# paper's). Until it is, the default stays the plant the controllers' model describes (the golden logs'
# plant); `--plant hardware` runs the rest. `nmpc-arm bench` keeps 'ideal' either way (a solve-time
# benchmark, a function of its seed).
DEFAULT_PLANT = "ideal"


def add_plant_arg(parser: argparse.ArgumentParser, default: str = DEFAULT_PLANT) -> None:
    """--plant: the plant profile the experiment runs on (actuator.with_profile) [default]."""
    from ..actuator.profile import PLANT_PROFILES

    parser.add_argument("--plant", choices=PLANT_PROFILES, default=default,
                        help="the simulated robot: 'hardware' (physical pneumatics, fabric, drift, delays, base "
                             "sway, bending, kinematic errors) or 'ideal' (the plant the controllers' model "
                             "describes) [%(default)s]")


def add_command_delay_arg(parser: argparse.ArgumentParser) -> None:
    """--command-delay: when each command reaches the robot (experiments.setup.COMMAND_DELAY_CHOICES)."""
    from ..experiments.setup import COMMAND_DELAY_CHOICES, DEFAULT_COMMAND_DELAY

    parser.add_argument("--command-delay", choices=COMMAND_DELAY_CHOICES, default=DEFAULT_COMMAND_DELAY,
                        help="when each command reaches the robot: 'solve_time' (after the controller's measured "
                             "solve time, as on hardware; varies from run to run), 'period' (one control period "
                             "later), 'none' (at its tick) or 'auto' ('solve_time' on the hardware plant, 'none' "
                             "on the ideal one); 'period' and 'none' make a run a function of its seed "
                             "[%(default)s]")


def add_experiment_args(parser: argparse.ArgumentParser, controllers: Sequence[str] | None = None,
                        several: bool = True, command_delay: bool = True) -> None:
    """--full, --model, --plant, --command-delay, --oracle, --controller-delay-ms and (if controllers: the
    defaults) --controller for an experiment subcommand; --controller is repeatable with several, else one
    name; no --command-delay without command_delay (a wall-clock experiment, whose delays are real)."""
    from ..control.registry import controller_names
    from ..experiments.setup import AUTO_CONTROLLER_DELAY

    parser.add_argument("--full", action="store_true", help="the whole protocol (long) instead of the short form")
    add_model_arg(parser)
    add_plant_arg(parser)
    if command_delay:
        add_command_delay_arg(parser)
    parser.add_argument("--oracle", action="store_true",
                        help="controllers see the true state instead of the real estimator's")
    parser.add_argument("--controller-delay-ms", type=_delay_ms, default=0.0, metavar="MS",
                        help=f"actuation delay the controllers compensate [ms] (predicted through with their own "
                             f"model and the commands in flight) or '{AUTO_CONTROLLER_DELAY}': on --plant hardware "
                             "the robot's identified command-to-pressure delay (a pressure step, about 21.5 ms) + one "
                             "control period for the solve time, 0 on the ideal plant (every controller gets it: on "
                             "the hardware plant it helped the coupled ones and destabilised four-state, measured on "
                             "four-state's ideal-plant fit: docs/realtime.md) [%(default)s: none]")
    if controllers is not None:
        if several:
            parser.add_argument("--controller", action="append", choices=controller_names(), default=None,
                                help=f"controller (repeat for several) [{', '.join(controllers)}]")
        else:
            parser.add_argument("--controller", choices=controller_names(), default=controllers[0],
                                help="controller [%(default)s]")


def _delay_ms(text: str) -> float | str:
    """argparse type of --controller-delay-ms: 'auto' or a finite number >= 0 [ms]."""
    from ..cli import non_negative_float
    from ..experiments.setup import AUTO_CONTROLLER_DELAY

    return text if text == AUTO_CONTROLLER_DELAY else non_negative_float(text)


def add_experiment_parser(sub: argparse._SubParsersAction, name: str, help_text: str,
                          run: Callable[[argparse.Namespace], int], controllers: Sequence[str] | None = None,
                          several: bool = True, params_default: str | None = None,
                          command_delay: bool = True) -> argparse.ArgumentParser:
    """Subparser `name` with cli.add_common's options (--params default params_default, else add_common's),
    add_experiment_args' (command_delay: with --command-delay), the executor's (--workers, default 1: in
    process; --scheduler; --time-limit) and func=run; returned for the command's own options."""
    from ..cli import add_common
    from .workers import add_executor_args

    p = sub.add_parser(name, help=help_text)
    if params_default is None:
        add_common(p)
    else:
        add_common(p, params_default=params_default)
    add_experiment_args(p, controllers, several=several, command_delay=command_delay)
    add_executor_args(p, default_workers=1)
    p.set_defaults(func=run)
    return p


def resolve_run(args: argparse.Namespace) -> tuple[Any, Any, str]:
    """(true params, the controllers' models (models.ControllerModels: each controller's own form), model
    description) from parsed --params / --model / --plant (the true params carry the hardware of the
    'hardware' profile; the models never do)."""
    from ..actuator.profile import with_profile
    from ..models import controller_models
    from ..params import resolve_params

    true_params = with_profile(resolve_params(args.params), getattr(args, "plant", "ideal"))
    models = controller_models(args.model, true_params)
    return true_params, models, models.description


def experiment_config(args: argparse.Namespace, config_cls: Any, *fields: Any, true_params: Any = None,
                      **changes: Any) -> Any:
    """config_cls.full(*fields) under --full, else config_cls(*fields); oracle from --oracle, command_delay from
    --command-delay, controller_delay_s from --controller-delay-ms ('auto': experiments.setup.
    resolve_controller_delay on true_params, the robot the experiment runs on), then changes."""
    from ..experiments.setup import AUTO_CONTROLLER_DELAY, resolve_controller_delay

    config = config_cls.full(*fields) if args.full else config_cls(*fields)
    delay = args.controller_delay_ms
    if delay == AUTO_CONTROLLER_DELAY:
        if true_params is None:
            raise TypeError("experiment_config: --controller-delay-ms auto needs true_params")
        delay_s = resolve_controller_delay(delay, true_params)
    else:
        delay_s = delay / 1e3
    return dataclasses.replace(config, oracle=args.oracle, command_delay=args.command_delay,
                               controller_delay_s=delay_s, **changes)


def finish_experiment(args: argparse.Namespace, payload: dict, model_desc: str, table: Callable[[dict], str],
                      plot: Callable[[Path], None] | None = None) -> int:
    """Record the controllers' model in payload, print table(payload), call plot(--out dir) if --out and
    plot, write --json (results.write_results); returns the exit code 0."""
    from ..results import write_results

    payload["model"] = model_desc
    print(table(payload))
    if args.out and plot is not None:
        plot(Path(args.out))
    write_results(args.json, payload, args.params, args.seed)
    return 0
