"""One module per `nmpc-arm` subcommand; the helpers the experiment subcommands share.

Imports stay inside the functions, as in the subcommand modules, so `nmpc-arm --help` loads nothing heavy.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def add_experiment_parser(sub: argparse._SubParsersAction, name: str, help_text: str,
                          run: Callable[[argparse.Namespace], int], controllers: Sequence[str] | None = None,
                          several: bool = True, params_default: str | None = None) -> argparse.ArgumentParser:
    """Subparser `name` with cli.add_common's options (--params default params_default, else add_common's),
    setup.add_experiment_args' (--full, --model, --oracle, --controller if controllers) and func=run;
    returned for the command's own options."""
    from ..cli import add_common
    from ..experiments.setup import add_experiment_args

    p = sub.add_parser(name, help=help_text)
    if params_default is None:
        add_common(p)
    else:
        add_common(p, params_default=params_default)
    add_experiment_args(p, controllers, several=several)
    p.set_defaults(func=run)
    return p


def experiment_config(args: argparse.Namespace, config_cls: Any, *fields: Any, **changes: Any) -> Any:
    """config_cls.full(*fields) under --full, else config_cls(*fields); oracle from --oracle, then changes."""
    config = config_cls.full(*fields) if args.full else config_cls(*fields)
    return dataclasses.replace(config, oracle=args.oracle, **changes)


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
