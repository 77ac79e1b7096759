"""Markdown tables of experiment results (the payloads the run_* functions return)."""

from __future__ import annotations

import math
from collections.abc import Sequence


def fmt(value, digits: int = 3) -> str:
    """A number for a table: '–' for None/NaN, fixed digits otherwise."""
    if value is None:
        return "–"
    if isinstance(value, (int,)) and not isinstance(value, bool):
        return str(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A GitHub-flavoured markdown table; cells are formatted with fmt."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(c if isinstance(c, str) else fmt(c) for c in row) + " |")
    return "\n".join(lines)


def step_series_table(payload: dict) -> str:
    """Mean rise / settling / overshoot per controller, with the paper's Table 1 rows."""
    rows = []
    for name, res in payload["by_controller"].items():
        m = res["mean"]
        rows.append([name, m["rise_time_s"], m["settling_time_s"], fmt(m["overshoot_pct"], 2),
                     f"{m['settled']}/{len(res['steps'])}", fmt(m["abs_steady_state_error_deg"], 2),
                     fmt(res["solve_time"]["mean_ms"], 2)])
    for name, fig in payload.get("paper_table1", {}).items():
        rows.append([f"paper (hardware) {name}", fig["rise_time_s"], fig["settling_time_s"],
                     fmt(fig["overshoot_pct"], 2), "–", "–", "–"])
    return markdown_table(["controller", "rise [s]", "settling [s]", "overshoot [%]", "settled",
                           "mean abs. final error [deg]", "solve mean [ms]"], rows)


def step_series_sweep_table(payload: dict) -> str:
    """The step-series sweep (payload["sweep"]): a row per (controller, Q, α scale)."""
    rows = [[r["controller"], "default" if r["q_weight"] is None else fmt(r["q_weight"], 1), fmt(r["alpha_scale"], 2),
             r["mean"]["rise_time_s"], r["mean"]["settling_time_s"], fmt(r["mean"]["overshoot_pct"], 2),
             fmt(r["mean"]["abs_steady_state_error_deg"], 2)] for r in payload["sweep"]]
    return markdown_table(["controller", "Q [1/rad²]", "α, β scale", "rise [s]", "settling [s]", "overshoot [%]",
                           "mean abs. final error [deg]"], rows)


def step_series_report(payload: dict) -> str:
    """step_series_table, then step_series_sweep_table when the payload has a sweep."""
    tables = [step_series_table(payload)]
    if payload.get("sweep"):
        tables.append(step_series_sweep_table(payload))
    return "\n\n".join(tables)


def multi_step_table(payload: dict) -> str:
    """Per-joint rise / settling / overshoot / final error, one row per (controller, joint)."""
    rows = []
    for name, res in payload["by_controller"].items():
        for j in res["joints"]:
            rows.append([name, j["joint"], fmt(j["to_deg"], 1), j["rise_time_s"], j["settling_time_s"],
                         fmt(j["overshoot_pct"], 2), fmt(j["steady_state_error_deg"], 2)])
        rows.append([name, "end effector", "–", "–", "–", "–", f"{fmt(res['ee_error_cm'], 2)} cm"])
    return markdown_table(["controller", "joint", "goal [deg]", "rise [s]", "settling [s]", "overshoot [%]",
                           "final error [deg]"], rows)


def repeatability_table(results: Sequence[dict]) -> str:
    """Per (controller, pose, protocol): ISO 9283 RP, the paper's 99.8 % radius (fitted Gaussian and
    empirical) and the accuracy, with the paper's Table 2 value (a 99.8 % radius)."""
    rows = []
    for res in results:
        for p in res["poses"]:
            for protocol, f in p.get("by_protocol", {p.get("protocol", "independent"): p}).items():
                rows.append([res["controller"], p["pose"], protocol, f["trials"], fmt(f["rp_cm"], 3),
                             fmt(f.get("rp998_fitted_cm"), 3), fmt(f.get("rp998_empirical_cm"), 3),
                             fmt(f["accuracy_cm"], 2), fmt(res.get("paper_rp_cm", {}).get(p["pose"]), 2)])
    return markdown_table(["controller", "pose", "protocol", "trials", "RP ISO 9283 [cm]", "99.8 % radius, fitted [cm]",
                           "99.8 % radius, empirical [cm]", "accuracy [cm]", "paper (99.8 % radius) [cm]"], rows)


def pick_place_table(results: Sequence[dict]) -> str:
    """Picked / placed / placement error per (controller, payload), nominal and sweep."""
    rows = []
    for res in results:
        for r in [res, *res.get("sweep", [])]:
            err = r["placement_error_cm"]
            rows.append([r["controller"], fmt(r["payload_kg"], 2), r["trials"], r["picked"], r["placed"],
                         fmt(float(sum(err) / len(err)) if err else float("nan"), 2),
                         fmt(max(err) if err else float("nan"), 2)])
    return markdown_table(["controller", "payload [kg]", "trials", "picked", "placed",
                           "mean placement error [cm]", "max [cm]"], rows)


def solve_time_table(stats: dict[str, dict]) -> str:
    """mean / median / p99 / max [ms] and steps per controller."""
    rows = [[name, s["mean_ms"], s["median_ms"], s["p99_ms"], s["max_ms"], s["steps"]] for name, s in stats.items()]
    return markdown_table(["controller", "mean [ms]", "median [ms]", "p99 [ms]", "max [ms]", "steps"], rows)


def bench_table(payload: dict) -> str:
    """`nmpc-arm bench`: per-controller solve-time table and the plant's real-time factor."""
    def cpu(s: dict) -> str:
        c = s.get("cpu_ms")
        return f"{c['median_ms']:.3f} / {c['p99_ms']:.3f}" if c else "–"

    rows = [[name, s.get("rate_hz", 300.0), s["mean_ms"], s["median_ms"], s["p99_ms"], s["max_ms"], cpu(s), s["steps"],
             s["fallback_steps"], ", ".join(f"{k} {v:.3f}" for k, v in s["info_mean_ms"].items()) or "–"]
            for name, s in payload["controllers"].items()]
    table = markdown_table(["controller", "rate [Hz]", "mean [ms]", "median [ms]", "p99 [ms]", "max [ms]",
                            "CPU median / p99 [ms]", "steps", "fallbacks", "info timings, mean [ms]"], rows)
    by = payload.get("plant_realtime_factor_by_profile")
    rtf = (", ".join(f"{prof} {v['wall']:.1f}× wall / {v['cpu']:.1f}× CPU time" for prof, v in by.items()) if by
           else f"{payload['plant_realtime_factor']:.1f}×")
    return f"{table}\n\nplant real-time factor: {rtf} ({payload['scenario']})"


def _sqp_cell(r: dict) -> str:
    """SQP iterations per step, mean / max, and for an iterated variant the fraction of converged steps and
    the largest step and defect reached."""
    its = f"{fmt(r.get('iterations_mean', 1.0), 2)} / {r.get('iterations_max', 1)}"
    sqp = r.get("sqp")
    if sqp is None:
        return its
    return (f"{its} ({100 * sqp['converged_fraction']:.0f} %, {sqp['step_kpa_max']:.1e}, "
            f"{sqp['defect_rad_s2_max']:.1e})")


def rti_bench_table(payload: dict) -> str:
    """`nmpc-arm bench-rti`: per variant the step and latency statistics [ms], the mean split [ms], the QP's
    working-set changes, fallbacks and the final error, under the load averages of the run."""
    rows = []
    for name, r in payload["variants"].items():
        s, lat, sp = r["step"], r["latency"], r["split_mean_ms"]
        rows.append([name, r["nz"], s["mean_ms"], s["median_ms"], s["p99_ms"], s["max_ms"], lat["mean_ms"],
                     lat["p99_ms"], lat["max_ms"], sp["model"], sp["condense"], sp["qp"], sp["overhead"],
                     fmt(r["qp_iterations_mean"], 2), _sqp_cell(r), r["fallbacks"], r["final_error_deg"]])
    table = markdown_table(["variant", "nz", "mean [ms]", "median", "p99", "max", "latency mean", "p99", "max",
                            "model", "condense", "QP", "overhead", "QP iterations", "SQP iterations mean / max "
                            "(converged, max step [kPa], max defect [rad/s²])", "fallbacks", "final error [deg]"], rows)
    lb, la, c = payload["load_before"], payload["load_after"], payload["config"]
    return (f"{table}\n\nload average before {lb[0]:.2f} {lb[1]:.2f} {lb[2]:.2f}, after {la[0]:.2f} {la[1]:.2f} "
            f"{la[2]:.2f}; {payload['cpus']} CPUs; {c['steps']} steps, {c['warmup']} warm-up")
