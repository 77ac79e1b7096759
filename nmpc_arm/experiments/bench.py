"""The solve-time benchmarks: every controller on one closed-loop scenario (`nmpc-arm bench`), and variants
of the real-time NMPC interleaved step by step (`nmpc-arm bench-rti`, docs/realtime.md).

run_bench. Scenario: the King Louie arm at rest at q = 0, all actuated joints stepped to
setup.MULTI_STEP_POSE_DEG, duration_s of closed loop at 300 Hz with the ORACLE estimator (true state: the
timings are the controller's alone, not the mocap fit's). Times are the runner's wall time of each
controller.step call, i.e. per control step for the whole arm. Any per-step timing split a controller
reports in ControlStep.info (numeric entries whose key ends in '_s') is averaged too.

run_rti_bench. Every variant gets its own RealtimeNmpc and its own plant (ArmDynamics RK4, plant_substeps
steps per control step) and all variants advance together, one control step each in turn (the order
rotates every step), so the machine's load affects them alike. Reported per variant after the warm-up:
the statistics of the whole step and of the feedback latency, and the mean split (model, condense, QP,
overhead), with the load average before and after.
"""

from __future__ import annotations

import importlib
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..console import progress, stdout_to_stderr
from ..control.registry import controller_names, make_controller
from ..control.settings import DT_CONTROL_S, RtiSettings, SqpSettings
from ..errors import ParameterError
from ..models import ControllerModels, controller_params
from ..params import ArmParams
from ..plant import realtime_factors
from ..runner import GoalSchedule
from ..signals import ControlStep, StateEstimate
from .run_logs import RunLogSaver
from .setup import MULTI_STEP_POSE_DEG, TrialSpec, run_trial, solve_time_stats


@dataclass(frozen=True)
class BenchConfig:
    """controllers: names (None: every one without an observer); duration_s [s] of closed loop per controller;
    pose_deg: the step's goal [deg]; plant_seconds [s]: simulated time for plant_realtime_factor."""

    controllers: tuple[str, ...] | None = None
    duration_s: float = 2.0
    pose_deg: tuple[float, ...] = MULTI_STEP_POSE_DEG
    plant_seconds: float = 2.0


class _RecordingController:
    """Forwards the Controller protocol and keeps the timing entries of each step's info and the step's
    thread CPU time [s] (cpu_s: what the step cost the core it ran on, preemption by other jobs left out)."""

    def __init__(self, inner) -> None:
        self.inner, self.name, self.dt_s = inner, inner.name, inner.dt_s
        self.timings: dict[str, list[float]] = {}
        self.cpu_s: list[float] = []

    def reset(self, estimate: StateEstimate, u_prev_kpa: np.ndarray | None = None) -> None:
        self.inner.reset(estimate, u_prev_kpa)

    def step(self, t_s: float, estimate: StateEstimate, goal_rad: np.ndarray) -> ControlStep:
        c0 = time.thread_time()
        out = self.inner.step(t_s, estimate, goal_rad)
        self.cpu_s.append(time.thread_time() - c0)
        for key, value in (out.info or {}).items():
            if key.endswith("_s") and isinstance(value, (int, float, np.floating)) and math.isfinite(float(value)):
                self.timings.setdefault(key, []).append(float(value))
        return out


def run_bench(config: BenchConfig, true_params: ArmParams, model_params: ArmParams | ControllerModels, seed: int = 0,
              out_dir: str | Path | None = None) -> dict:
    """Payload {"controllers": {NAME: {"mean_ms", "median_ms", "p99_ms", "max_ms", "steps" (wall clock),
    "cpu_ms" (the same statistics of the step's thread CPU time: robust to other jobs on a shared machine),
    "info_mean_ms", "fallback_steps", "build_s", "rate_hz"}}, "plant_realtime_factor" (ideal, wall clock),
    "plant_realtime_factor_by_profile" ({profile: {"wall", "cpu"}}), "scenario", "config", "logs"};
    with out_dir, each controller's run log is saved there (run_logs: runs/bench/<controller>/step.npz)."""
    names = config.controllers or controller_names(offset_free=False)
    goal = np.radians(config.pose_deg)
    out, runs = {}, RunLogSaver(out_dir, "bench")
    for name in names:
        progress(f"bench: {name}, {config.duration_s:g} s closed loop")
        t0 = time.perf_counter()
        ctrl = _RecordingController(make_controller(name, controller_params(model_params, name)))
        build = time.perf_counter() - t0
        log = run_trial(true_params, ctrl, TrialSpec(GoalSchedule.constant(goal), config.duration_s, seed=seed,
                                                     oracle=True))
        out[name] = {**solve_time_stats(log["solve_time_s"]), "cpu_ms": solve_time_stats(np.asarray(ctrl.cpu_s)),
                     "info_mean_ms": {k: 1e3 * float(np.mean(v)) for k, v in ctrl.timings.items()},
                     "fallback_steps": int(log["fallback_used"].sum()), "build_s": build,
                     "rate_hz": 1.0 / ctrl.dt_s}
        runs.save(log, name, "step")
    progress("bench: plant real-time factor (ideal and hardware profiles)")
    by_profile = realtime_factors(true_params, config.plant_seconds)
    return {"controllers": out, "plant_realtime_factor": by_profile["ideal"]["wall"],
            "plant_realtime_factor_by_profile": by_profile, "config": asdict(config), "logs": runs.paths,
            "scenario": f"{true_params.name}: step from q = 0 to {list(config.pose_deg)} deg, oracle estimator, "
                        f"{config.duration_s:g} s at each controller's rate (rate_hz; 300 Hz unless the controller "
                        "sets its own, e.g. nmpc-rti-1k), plant at its default step or one dividing the period"}


# --------------------------------------------------------------------------- RealtimeNmpc variants

RTI_GOAL_DEG = (40.0, 30.0, 20.0, 60.0, 30.0)
# Named variants: the RtiSettings fields they change.
RTI_VARIANTS: dict[str, dict] = {
    "blocked": {},
    "unblocked": {"blocks": None},
    "interpreted": {"codegen": False},
}
# Named variants of the SQP iterated per step ('nmpc-sqp'): the SqpSettings fields they change.
SQP_VARIANTS: dict[str, dict] = {
    "sqp": {},
    "sqp-converged": {"time_budget_s": math.inf},
    "sqp-unblocked": {"blocks": None},
}
_SQP_INFO = ("sqp_converged", "sqp_step_kpa", "sqp_defect_rad_s2")   # SqpNmpc's convergence report
_RTI_TIMINGS = ("latency_s", "prepare_s", "model_s", "condense_s", "qp_s", "overhead_s")


@dataclass(frozen=True)
class RtiBenchConfig:
    """steps: control steps per variant; warmup: steps left out of the figures; dt_s [s] control period;
    plant_substeps: RK4 steps of the plant per control step; goal_deg (na,) [deg]; variants: names of
    RTI_VARIANTS or SQP_VARIANTS, or NAME=MODULE:CLASS for a controller class importable by that path and taking
    (params, weights, settings) (e.g. a changed copy of RealtimeNmpc); cache_dir: compiled-code cache."""

    steps: int = 900
    warmup: int = 30
    dt_s: float = DT_CONTROL_S
    plant_substeps: int = 3
    goal_deg: tuple[float, ...] = RTI_GOAL_DEG
    variants: tuple[str, ...] = ("blocked", "unblocked")
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.warmup < self.steps:
            raise ParameterError("warmup", self.warmup, f"0 <= warmup < steps = {self.steps}", "RtiBenchConfig")
        if not self.variants or len(set(self.variants)) != len(self.variants):
            raise ParameterError("variants", self.variants, "at least one, each name once", "RtiBenchConfig")
        for v in self.variants:
            if v not in RTI_VARIANTS and v not in SQP_VARIANTS and not ("=" in v and ":" in v.split("=", 1)[1]):
                names = sorted(RTI_VARIANTS) + sorted(SQP_VARIANTS)
                raise ParameterError("variants", v, f"one of {names} or NAME=MODULE:CLASS", "RtiBenchConfig")


def _rti_variant(variant: str, params: ArmParams, config: RtiBenchConfig):
    """The controller of one variant: the registry's 'nmpc-rti' (or 'nmpc-sqp') with the variant's
    settings, or the NAME=MODULE:CLASS class built with the default RtiSettings."""
    settings = RtiSettings(dt_s=config.dt_s, cache_dir=config.cache_dir)
    if variant in RTI_VARIANTS:
        return make_controller("nmpc-rti", params, settings=replace(settings, **RTI_VARIANTS[variant]))
    if variant in SQP_VARIANTS:
        sqp = SqpSettings(dt_s=config.dt_s, cache_dir=config.cache_dir, **SQP_VARIANTS[variant])
        return make_controller("nmpc-sqp", params, settings=sqp)
    module, cls = variant.split("=", 1)[1].split(":", 1)
    return getattr(importlib.import_module(module), cls)(params, None, settings)


def run_rti_bench(config: RtiBenchConfig, params: ArmParams) -> dict:
    """Run every variant of config interleaved on `params` (controller model = plant). Payload
    {"config", "load_before", "load_after", "machine", "cpus", "wall_s", "variants": {NAME: {"step",
    "latency" (solve_time_stats), "split_mean_ms", "qp_iterations_mean", "qp_iterations_max",
    "fallbacks", "final_error_deg", "nz", "m", "iterations_mean", "iterations_max", and for an SqpNmpc "sqp":
    {"converged_fraction", "step_kpa_max", "defect_rad_s2_max"}}}}. What the solvers print on stdout goes to stderr."""
    with stdout_to_stderr():
        return _run_rti_bench(config, params)


def _run_rti_bench(config: RtiBenchConfig, params: ArmParams) -> dict:
    from ..dynamics import ArmDynamics

    t_start = time.perf_counter()
    dyn = ArmDynamics(params)
    plant = dyn.rk4_step(config.dt_s / config.plant_substeps)
    n, idx = params.n_joints, list(params.actuated_indices)
    x_init = np.concatenate([np.zeros(2 * n), dyn.static_pressures(np.zeros(n))])
    goal = np.radians(config.goal_deg)
    names = list(config.variants)
    ctrls = {v: _rti_variant(v, params, config) for v in names}
    xs = {v: x_init.copy() for v in names}
    for c in ctrls.values():
        c.reset(StateEstimate(0.0, x_init[:n], x_init[n:2 * n], x_init[2 * n:]))
    rec = {v: {k: [] for k in ("solve_time_s", *_RTI_TIMINGS, "qp_iterations", "iterations", *_SQP_INFO)}
           for v in names}
    fallbacks = dict.fromkeys(names, 0)
    load_before = os.getloadavg()
    for i in range(config.steps):
        for v in names[i % len(names):] + names[:i % len(names)]:
            x = xs[v]
            est = StateEstimate(i * config.dt_s, x[:n].copy(), x[n:2 * n].copy(), x[2 * n:].copy())
            out = ctrls[v].step(i * config.dt_s, est, goal)
            for _ in range(config.plant_substeps):
                x = np.asarray(plant(x, out.u_kpa)).reshape(-1)
            xs[v] = x
            fallbacks[v] += int(out.fallback_used)
            if i >= config.warmup:
                rec[v]["solve_time_s"].append(out.solve_time_s)
                for k in _RTI_TIMINGS:
                    rec[v][k].append(out.info.get(k, np.nan))
                rec[v]["qp_iterations"].append(out.info.get("qp_iterations", -1))
                rec[v]["iterations"].append(out.iterations)
                for k in _SQP_INFO:
                    rec[v][k].append(float(out.info.get(k, np.nan)))
    load_after = os.getloadavg()
    variants = {}
    for v in names:
        r = rec[v]
        variants[v] = {
            "step": solve_time_stats(r["solve_time_s"]), "latency": solve_time_stats(r["latency_s"]),
            "split_mean_ms": {k[:-2]: 1e3 * float(np.mean(r[k])) for k in _RTI_TIMINGS[1:]},
            "qp_iterations_mean": float(np.mean(r["qp_iterations"])),
            "qp_iterations_max": int(np.max(r["qp_iterations"])),
            "fallbacks": fallbacks[v], "final_error_deg": float(np.degrees(np.abs(xs[v][idx] - goal)).max()),
            "nz": int(ctrls[v].nz), "m": int(ctrls[v].m),
            "iterations_mean": float(np.mean(r["iterations"])), "iterations_max": int(np.max(r["iterations"])),
        }
        if np.isfinite(r["sqp_converged"]).all():   # an iterated variant (SqpNmpc): how far it got
            variants[v]["sqp"] = {"converged_fraction": float(np.mean(r["sqp_converged"])),
                                  "step_kpa_max": float(np.max(r["sqp_step_kpa"])),
                                  "defect_rad_s2_max": float(np.max(r["sqp_defect_rad_s2"]))}
    return {"config": asdict(config), "load_before": load_before, "load_after": load_after,
            "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "wall_s": time.perf_counter() - t_start, "variants": variants}
