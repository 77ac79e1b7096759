"""Experiment 5: the decoupled four-state MPC against the coupled NMPC on the same plant and weights.

Both controllers run: the multi-joint step (setup.MULTI_STEP_POSE_DEG), the three gravity-loaded test
poses (steady-state joint and end-effector errors, from the repeatability trials), ISO 9283
repeatability, and pick-and-place with the nominal payload plus a payload sweep. Solve times come from
the runner's per-step wall times of every run. ``make demo`` runs the short default.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..params import ArmParams
from . import plots, report
from .multi_step import MultiStepConfig, run_multi_step
from .pick_place import PickPlaceConfig, run_pick_place
from .repeatability import RepeatabilityConfig, run_repeatability
from .setup import DT_CONTROL_S, MULTI_STEP_POSE_DEG, solve_time_stats


@dataclass(frozen=True)
class CompareConfig:
    """decoupled, coupled: controller names; multi_step_s [s]; trials, hold_s [s] of repeatability;
    pick_trials at payload_kg [kg]; sweep_kg, sweep_trials: the payload sweep; pick_approach_s,
    pick_carry_s [s]; oracle: controllers see the true state (default: the real estimators)."""

    decoupled: str = "four-state"
    coupled: str = "nmpc-rti"
    multi_step_s: float = 2.5
    trials: int = 2
    hold_s: float = 2.5
    pick_trials: int = 1
    payload_kg: float = 0.2
    sweep_kg: tuple[float, ...] = (0.4,)
    sweep_trials: int = 1
    pick_approach_s: float = 2.5
    pick_carry_s: float = 2.5
    oracle: bool = False

    @staticmethod
    def full(decoupled: str = "four-state", coupled: str = "nmpc-rti") -> CompareConfig:
        return CompareConfig(decoupled=decoupled, coupled=coupled, multi_step_s=6.0, trials=10, hold_s=6.0,
                             pick_trials=10, sweep_kg=(0.0, 0.1, 0.3, 0.5), sweep_trials=3,
                             pick_approach_s=4.0, pick_carry_s=5.0)


def _side(name: str, config: CompareConfig, true_params: ArmParams, model_params: ArmParams, seed: int) -> tuple:
    ms, ms_logs = run_multi_step(MultiStepConfig(controllers=(name,), pose_deg=MULTI_STEP_POSE_DEG,
                                                 duration_s=config.multi_step_s, oracle=config.oracle),
                                 true_params, model_params, seed)
    rep, rep_logs = run_repeatability(RepeatabilityConfig(controller=name, trials=config.trials,
                                                          hold_s=config.hold_s, oracle=config.oracle),
                                      true_params, model_params, seed)
    pp, pp_logs = run_pick_place(PickPlaceConfig(controller=name, payload_kg=config.payload_kg,
                                                 trials=config.pick_trials, sweep_kg=config.sweep_kg,
                                                 sweep_trials=config.sweep_trials,
                                                 approach_s=config.pick_approach_s, carry_s=config.pick_carry_s,
                                                 oracle=config.oracle),
                                 true_params, model_params, seed)
    logs = [*ms_logs.values(), *(lg for pose in rep_logs.values() for lg in pose), *pp_logs]
    solve = np.concatenate([lg["solve_time_s"] for lg in logs])
    res = ms["by_controller"][name]
    finite = [j for j in res["joints"] if math.isfinite(j["settling_time_s"] or math.nan)]
    side = {
        "controller": name,
        "multi_step": {"pose_deg": res["pose_deg"], "joints": res["joints"], "ee_error_cm": res["ee_error_cm"],
                       "max_abs_error_deg": res["max_abs_error_deg"],
                       "mean_rise_time_s": float(np.nanmean([j["rise_time_s"] for j in res["joints"]])),
                       "settled_joints": len(finite)},
        "gravity_poses": [{"pose": p["pose"], "joint_error_deg": p["joint_error_deg"],
                           "max_abs_error_deg": float(np.max(np.abs(p["joint_error_deg"]))),
                           "ee_error_cm": p["accuracy_cm"]} for p in rep["poses"]],
        "repeatability": {"controller": name, "poses": [{k: p[k] for k in ("pose", "trials", "rp_cm", "accuracy_cm")}
                                                        for p in rep["poses"]]},
        "pick_place": {k: pp[k] for k in ("controller", "payload_kg", "trials", "picked", "placed",
                                          "placement_error_cm", "pick_error_cm")},
        "payload_sweep": [{k: s[k] for k in ("payload_kg", "trials", "picked", "placed", "placement_error_cm")}
                          for s in pp["sweep"]],
        "solve_time": solve_time_stats(solve),
        "fallback_steps": int(sum(int(lg["fallback_used"].sum()) for lg in logs)),
    }
    artefacts = {"multi_step_log": ms_logs[name], "repeatability": rep, "pick_place": pp,
                 "pick_log": pp_logs[0] if pp_logs else None, "solve": solve}
    return side, artefacts


def compare_table(payload: dict) -> str:
    """ONE markdown table: the figures of both controllers side by side."""
    d, c = payload["decoupled"], payload["coupled"]
    dm, cm = d["multi_step"], c["multi_step"]
    rows = [["multi-step: max abs. final joint error [deg]", dm["max_abs_error_deg"], cm["max_abs_error_deg"]],
            ["multi-step: end-effector error [cm]", dm["ee_error_cm"], cm["ee_error_cm"]],
            ["multi-step: mean rise time [s]", dm["mean_rise_time_s"], cm["mean_rise_time_s"]],
            ["multi-step: joints settled (2 % band)", f"{dm['settled_joints']}/{len(dm['joints'])}",
             f"{cm['settled_joints']}/{len(cm['joints'])}"]]
    for gd, gc in zip(d["gravity_poses"], c["gravity_poses"], strict=True):
        rows.append([f"{gd['pose']}: max abs. joint error [deg]", gd["max_abs_error_deg"], gc["max_abs_error_deg"]])
        rows.append([f"{gd['pose']}: end-effector error (accuracy) [cm]", gd["ee_error_cm"], gc["ee_error_cm"]])
    for rd, rc in zip(d["repeatability"]["poses"], c["repeatability"]["poses"], strict=True):
        rows.append([f"{rd['pose']}: RP ({rd['trials']} trials) [cm]", report.fmt(rd["rp_cm"], 3),
                     report.fmt(rc["rp_cm"], 3)])
    for pd_, pc in zip([d["pick_place"], *d["payload_sweep"]], [c["pick_place"], *c["payload_sweep"]], strict=True):
        m = report.fmt(pd_["payload_kg"], 2)
        rows.append([f"pick-place {m} kg: picked / placed of trials",
                     f"{pd_['picked']} / {pd_['placed']} of {pd_['trials']}",
                     f"{pc['picked']} / {pc['placed']} of {pc['trials']}"])
        rows.append([f"pick-place {m} kg: mean placement error [cm]", float(np.mean(pd_["placement_error_cm"])),
                     float(np.mean(pc["placement_error_cm"]))])
    for key in ("mean_ms", "p99_ms"):
        rows.append([f"solve time {key[:-3]} [ms]", d["solve_time"][key], c["solve_time"][key]])
    rows.append(["fallback steps", d["fallback_steps"], c["fallback_steps"]])
    return report.markdown_table(["figure", f"decoupled ({d['controller']})", f"coupled ({c['controller']})"], rows)


def run_compare(config: CompareConfig, true_params: ArmParams, model_params: ArmParams, seed: int = 0,
                out_dir: str | Path | None = None) -> tuple[dict, str]:
    """Run both controllers through every experiment; write plots and compare.md to out_dir.
    Returns (payload {"decoupled", "coupled", "config", "period_s"}, markdown table)."""
    d, d_art = _side(config.decoupled, config, true_params, model_params, seed)
    c, c_art = _side(config.coupled, config, true_params, model_params, seed)
    payload = {"decoupled": d, "coupled": c, "config": asdict(config), "period_s": DT_CONTROL_S}
    table = compare_table(payload)
    if out_dir is not None:
        out = Path(out_dir)
        names = (config.decoupled, config.coupled)
        arts = (d_art, c_art)
        plots.plot_multi_step({n: a["multi_step_log"] for n, a in zip(names, arts, strict=True)},
                              out / "multi_step.png")
        plots.plot_repeatability({n: a["repeatability"] for n, a in zip(names, arts, strict=True)},
                                 out / "repeatability.png")
        if d_art["pick_log"] is not None:
            pp = d_art["pick_place"]
            plots.plot_pick_place({n: a["pick_log"] for n, a in zip(names, arts, strict=True)}, true_params,
                                  pp["pick_point_m"], pp["place_point_m"], pp["config"]["bucket_radius_cm"],
                                  out / "pick_place.png")
        plots.plot_solve_times({n: a["solve"] for n, a in zip(names, arts, strict=True)}, out / "solve_times.png",
                               DT_CONTROL_S)
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.md").write_text(f"# Decoupled vs coupled MPC\n\n{table}\n")
    return payload, table
