"""Benchmark RealtimeNmpc on the whole King Louie arm, several variants interleaved in one run.

Every variant gets its own controller and its own plant (ArmDynamics RK4 at 900 Hz, three sub-steps per
control step at 300 Hz) and all variants advance together, one control step each in turn (the order
rotates every step), so the machine's load affects them alike. Reported per variant, in ms per control
step after the warm-up: mean / median / p99 / max of the whole step, the feedback latency, and the
mean split (model, condense, QP, overhead), with the load average before and after.

    .venv/bin/python experiments/bench_rti.py                      # default variants
    .venv/bin/python experiments/bench_rti.py --variants blocked interpreted --steps 600
    .venv/bin/python experiments/bench_rti.py --module old=/tmp/rti_old.py   # another rti.py as a variant

A variant named NAME=PATH loads RealtimeNmpc from the file PATH (e.g. an older rti.py) so two versions can
be compared in the same run.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

GOAL_DEG = (40.0, 30.0, 20.0, 60.0, 30.0)


@dataclass(frozen=True)
class BenchConfig:
    """steps: control steps per variant; warmup: steps left out; dt_s [s] control period; plant_substeps:
    RK4 steps of the plant per control step; goal_deg (na,) [deg]; variants: names (see VARIANTS) or
    NAME=PATH of an rti.py file."""

    steps: int = 900
    warmup: int = 30
    dt_s: float = 1.0 / 300.0
    plant_substeps: int = 3
    goal_deg: tuple[float, ...] = GOAL_DEG
    variants: tuple[str, ...] = ("blocked", "unblocked")
    cache_dir: str | None = None


VARIANTS = {
    "blocked": {},
    "unblocked": {"blocks": None},
    "interpreted": {"compile": False},
}


def _load_module(path: str):
    """Import an rti.py from a file as a module of nmpc_arm.control (its relative imports work)."""
    name = "nmpc_arm.control._bench_" + os.path.splitext(os.path.basename(path))[0]
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def make_controller(variant: str, params, cfg: BenchConfig):
    from nmpc_arm.control import rti

    if "=" in variant:
        mod = _load_module(variant.split("=", 1)[1])
        return mod.RealtimeNmpc(params, cfg.dt_s, options=mod.RtiOptions(cache_dir=cfg.cache_dir))
    return rti.RealtimeNmpc(params, cfg.dt_s, options=rti.RtiOptions(cache_dir=cfg.cache_dir, **VARIANTS[variant]))


def _stats(values_s: np.ndarray) -> dict:
    ms = 1e3 * np.asarray(values_s, dtype=float)
    return {"mean": float(ms.mean()), "median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


def run(cfg: BenchConfig) -> dict:
    """Run all variants interleaved; returns {'load_before', 'load_after', 'variants': {name: figures}}."""
    from nmpc_arm.dynamics import ArmDynamics
    from nmpc_arm.params import king_louie_arm
    from nmpc_arm.signals import StateEstimate

    params = king_louie_arm()
    dyn = ArmDynamics(params)
    plant = dyn.rk4_step(cfg.dt_s / cfg.plant_substeps)
    n = params.n_joints
    x_init = np.concatenate([np.zeros(2 * n), dyn.static_pressures(np.zeros(n))])
    goal = np.radians(cfg.goal_deg)
    ctrls = {v: make_controller(v, params, cfg) for v in cfg.variants}
    xs = {v: x_init.copy() for v in cfg.variants}
    for c in ctrls.values():
        c.reset(StateEstimate(0.0, x_init[:n], x_init[n:2 * n], x_init[2 * n:]))
    keys = ("solve_time_s", "latency_s", "prepare_s", "model_s", "condense_s", "qp_s", "overhead_s")
    rec = {v: {k: [] for k in (*keys, "qp_iterations")} for v in cfg.variants}
    fallbacks = dict.fromkeys(cfg.variants, 0)
    names = list(cfg.variants)
    load_before = os.getloadavg()
    for i in range(cfg.steps):
        order = names[i % len(names):] + names[:i % len(names)]
        for v in order:
            x = xs[v]
            est = StateEstimate(i * cfg.dt_s, x[:n].copy(), x[n:2 * n].copy(), x[2 * n:].copy())
            out = ctrls[v].step(i * cfg.dt_s, est, goal)
            for _ in range(cfg.plant_substeps):
                x = np.asarray(plant(x, out.u_kpa)).reshape(-1)
            xs[v] = x
            fallbacks[v] += int(out.fallback_used)
            if i >= cfg.warmup:
                rec[v]["solve_time_s"].append(out.solve_time_s)
                for k in keys[1:]:
                    rec[v][k].append(out.info.get(k, np.nan))
                rec[v]["qp_iterations"].append(out.info.get("qp_iterations", -1))
    load_after = os.getloadavg()
    result = {"config": asdict(cfg), "load_before": load_before, "load_after": load_after,
              "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(), "variants": {}}
    for v in names:
        r = rec[v]
        err = np.degrees(np.abs(xs[v][list(params.actuated_indices)] - goal)).max()
        result["variants"][v] = {
            "step_ms": _stats(r["solve_time_s"]), "latency_ms": _stats(r["latency_s"]),
            "split_mean_ms": {k[:-2]: 1e3 * float(np.mean(r[k])) for k in keys[2:]},
            "qp_iterations_mean": float(np.mean(r["qp_iterations"])),
            "qp_iterations_max": int(np.max(r["qp_iterations"])),
            "fallbacks": fallbacks[v], "final_error_deg": float(err),
            "nz": int(ctrls[v].nz), "m": int(ctrls[v].m),
        }
    return result


def print_report(res: dict) -> None:
    lb, la = res["load_before"], res["load_after"]
    print(f"load average before {lb[0]:.2f} {lb[1]:.2f} {lb[2]:.2f}, after {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}; "
          f"{res['cpus']} CPUs; {res['config']['steps']} steps, {res['config']['warmup']} warm-up")
    print(f"{'variant':<22} {'nz':>4} {'mean':>6} {'median':>6} {'p99':>6} {'max':>6} | {'lat mean':>8} "
          f"{'p99':>6} {'max':>6} | {'model':>6} {'cond':>6} {'qp':>6} {'ovh':>6} | {'iters':>5} fb  err°")
    for v, r in res["variants"].items():
        s, lat, sp = r["step_ms"], r["latency_ms"], r["split_mean_ms"]
        print(f"{v[:22]:<22} {r['nz']:>4} {s['mean']:6.2f} {s['median']:6.2f} {s['p99']:6.2f} {s['max']:6.2f} | "
              f"{lat['mean']:8.2f} {lat['p99']:6.2f} {lat['max']:6.2f} | {sp['model']:6.3f} {sp['condense']:6.3f} "
              f"{sp['qp']:6.3f} {sp['overhead']:6.3f} | {r['qp_iterations_mean']:5.2f} {r['fallbacks']:>2} "
              f"{r['final_error_deg']:.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=BenchConfig.steps)
    ap.add_argument("--warmup", type=int, default=BenchConfig.warmup)
    ap.add_argument("--variants", nargs="+", default=list(BenchConfig.variants),
                    help=f"names from {sorted(VARIANTS)} or NAME=PATH of an rti.py file")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--json", default=None, help="write the figures to this file")
    a = ap.parse_args(argv)
    cfg = BenchConfig(steps=a.steps, warmup=a.warmup, variants=tuple(a.variants), cache_dir=a.cache_dir)
    t0 = time.perf_counter()
    res = run(cfg)
    res["wall_s"] = time.perf_counter() - t0
    print_report(res)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
