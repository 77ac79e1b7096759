"""Interleaved A/B timing of one controller in two versions of the code, in one process (docs/realtime.md,
"Issue 18: the regressions of the last bench, explained").

Each version is a package directory imported under its own name (e.g. a worktree of an older commit:
`git worktree add /tmp/ref af1be59`, then `--version ref=/tmp/ref/nmpc_arm`; every import inside the package
is relative, so the copy runs on its own modules). Each version builds the registry's controller from its
own identified models and is fed the same recorded estimates (a run log's q_est_rad, v_est_rad_s,
p_est_kpa and goal_rad, e.g. `nmpc-arm bench --out DIR`'s runs/bench/<controller>/step.npz), one step each
in turn, keeping its own command in force. Reported per version: the wall clock and thread CPU time of the
step (mean, median, p99, max after the warm-up), the mean solver iterations, and the largest command
difference from the first version [kPa].

    .venv/bin/python benchmarks/ab_replay.py RUNLOG.npz nmpc-rti --version main=nmpc_arm \\
        --version ref=/tmp/ref/nmpc_arm [--steps 300] [--warmup 10]
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _import_version(label: str, where: str, links: Path):
    """The package `where` (an importable name or a package directory) under a module name of its own."""
    if "/" not in where and not Path(where).is_dir():
        return importlib.import_module(where)
    name = f"ab_{label}"
    (links / name).symlink_to(Path(where).resolve(), target_is_directory=True)
    return importlib.import_module(name)


def _stats(seconds: list[float]) -> tuple[float, float, float, float]:
    ms = 1e3 * np.asarray(seconds)
    return float(ms.mean()), float(np.median(ms)), float(np.percentile(ms, 99)), float(ms.max())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="run log (.npz) whose estimates and goals are replayed")
    ap.add_argument("controller", help="registry name, e.g. four-state, nmpc-rti, nmpc")
    ap.add_argument("--version", action="append", required=True, metavar="LABEL=PACKAGE",
                    help="a version to time: an importable package name or a package directory (repeat)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=10)
    args = ap.parse_args(argv)
    with np.load(args.log) as npz:
        log = {k: npz[k] for k in ("t_s", "q_est_rad", "v_est_rad_s", "p_est_kpa", "goal_rad")}
    steps = min(args.steps, len(log["t_s"]))
    if not 0 <= args.warmup < steps:
        ap.error(f"--warmup {args.warmup}: 0 <= warmup < steps = {steps}")
    links = Path(tempfile.mkdtemp(prefix="ab_replay_"))
    atexit.register(shutil.rmtree, links, ignore_errors=True)
    sys.path.insert(0, str(links))
    versions = []
    for spec in args.version:
        label, _, where = spec.partition("=")
        pkg = _import_version(label, where or label, links)
        mod = {k: importlib.import_module(f"{pkg.__name__}.{k}") for k in ("params", "models", "signals",
                                                                          "control.registry")}
        models = mod["models"].identified_models(mod["params"].king_louie_arm())
        ctrl = mod["control.registry"].make_controller(args.controller,
                                                       mod["models"].controller_params(models, args.controller))
        versions.append({"label": label, "ctrl": ctrl, "estimate": mod["signals"].StateEstimate,
                         "wall": [], "cpu": [], "iters": [], "u": []})

    def estimate(v, k):
        return v["estimate"](float(log["t_s"][k]), log["q_est_rad"][k].copy(), log["v_est_rad_s"][k].copy(),
                             log["p_est_kpa"][k].copy())

    for v in versions:
        v["ctrl"].reset(estimate(v, 0))
    order = list(range(len(versions)))
    load0 = os.getloadavg()[0]
    for k in range(steps):
        t_s, goal = float(log["t_s"][k]), log["goal_rad"][k]
        for j in order:
            v = versions[j]
            est = estimate(v, k)
            c0, w0 = time.thread_time(), time.perf_counter()
            out = v["ctrl"].step(t_s, est, goal)
            v["wall"].append(time.perf_counter() - w0)
            v["cpu"].append(time.thread_time() - c0)
            v["iters"].append(out.iterations)
            v["u"].append(out.u_kpa)
        order = order[1:] + order[:1]
    print(f"{args.controller}: {steps} steps (warm-up {args.warmup}), load average {load0:.2f} -> "
          f"{os.getloadavg()[0]:.2f}")
    print("| version | wall mean / median / p99 / max [ms] | CPU mean / median / p99 / max [ms] | iterations | "
          "max command difference [kPa] |")
    print("|---|---|---|---|---|")
    u0 = np.asarray(versions[0]["u"])
    for v in versions:
        w, c = _stats(v["wall"][args.warmup:]), _stats(v["cpu"][args.warmup:])
        du = float(np.max(np.abs(np.asarray(v["u"]) - u0)))
        print(f"| {v['label']} | {' / '.join(f'{x:.3f}' for x in w)} | {' / '.join(f'{x:.3f}' for x in c)} | "
              f"{np.mean(v['iters'][args.warmup:]):.2f} | {du:.2e} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
