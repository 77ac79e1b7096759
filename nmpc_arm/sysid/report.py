"""The identification report: a markdown table of estimates vs truth and PNG figures (the paper's
Fig. 6: forward simulation with least-squares vs refined parameters vs measured, angle and velocity)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import atomic_path, write_atomic
from ..params import ArmParams
from .data import ExperimentLog
from .identify import SysidResult
from .mechanics import smooth
from .pressure import simulate_pressure


def plot_fit(result: SysidResult, log: ExperimentLog, path: Path) -> Path:
    """Angle and velocity per joint: measured (velocity: Savitzky–Golay), least squares, refined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sm = smooth(log)
    n = len(result.joints)
    fig, axes = plt.subplots(n, 2, figsize=(12, 2.2 * n + 0.6), sharex=True, squeeze=False)
    for i, fit in enumerate(result.joints):
        for col, (meas, ls, ref, unit) in enumerate((
                (log.q_rad[:, i], fit.q_sim_ls, fit.q_sim_refined, "deg"),
                (sm.v[:, i], fit.v_sim_ls, fit.v_sim_refined, "deg/s"))):
            ax = axes[i, col]
            ax.plot(log.t_s, np.degrees(meas), "k", lw=1.2, label="measured")
            ax.plot(log.t_s, np.degrees(ls), "C1--", lw=0.9, label="least squares")
            ax.plot(log.t_s, np.degrees(ref), "C0", lw=0.9, label="refined (output error)")
            ax.set_ylabel(f"{fit.joint}\n[{unit}]", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0, 0].set_title("joint angle")
    axes[0, 1].set_title("joint velocity")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path


def plot_pressures(result: SysidResult, log: ExperimentLog, path: Path) -> Path:
    """Commanded, measured and first-order-model pressure of every bladder."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = len(result.pressures)
    fig, axes = plt.subplots(m, 1, figsize=(10, 1.6 * m + 0.6), sharex=True, squeeze=False)
    for c, pf in enumerate(result.pressures):
        ax = axes[c, 0]
        model = simulate_pressure(pf.alpha_per_s, pf.beta_per_s, log.pd_kpa[:, c], log.p_kpa[0, c], log.dt_s)
        ax.plot(log.t_s, log.pd_kpa[:, c], color="0.6", lw=0.8, label="commanded")
        ax.plot(log.t_s, log.p_kpa[:, c], "k", lw=1.0, label="measured")
        ax.plot(log.t_s, model, "C0--", lw=0.9, label=f"model (VAF {pf.vaf_pct:.2f} %)")
        ax.set_ylabel(f"{pf.bladder}\n[kPa]", fontsize=8)
        ax.legend(fontsize=6, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)
    return path


def _fmt(v, digits=5) -> str:
    return "–" if v is None else f"{v:.{digits}g}"


def write_report(result: SysidResult, log: ExperimentLog, out_dir: str | Path, *, truth: ArmParams | None = None,
                 title: str = "System identification", notes: str = "", spread: list[dict] | None = None) -> Path:
    """Write sysid_report.md, sysid_fit.png, sysid_pressure.png into out_dir; returns the .md path.
    spread: identify.seed_spread rows (repeated identifications), tabulated when given."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fit_png = plot_fit(result, log, out / "sysid_fit.png")
    p_png = plot_pressures(result, log, out / "sysid_pressure.png")
    lines = [f"# {title}", "", notes, "",
             f"Log: {log.n_samples} samples at {1 / log.dt_s:.0f} Hz ({log.t_s[-1] - log.t_s[0]:.1f} s).", "",
             "## Estimates", "",
             "| joint | parameter | least squares | refined | truth | error LS [%] | error refined [%] |",
             "|---|---|---|---|---|---|---|"]
    for r in result.table(truth):
        lines.append(f"| {r['joint']} | {r['parameter']} | {_fmt(r['least_squares'])} | {_fmt(r['refined'])} | "
                     f"{_fmt(r['truth'])} | {_fmt(r['rel_error_ls_pct'], 3)} | {_fmt(r['rel_error_pct'], 3)} |")
    lines += ["", "## Fit quality", "",
              "| joint | regressor cond | angle MAE LS [deg] | angle MAE refined [deg] | angle RMS refined [deg] "
              "| angle VAF [%] | evaluations |",
              "|---|---|---|---|---|---|---|"]
    for f in result.joints:
        lines.append(f"| {f.joint} | {f.cond:.1f} | {np.degrees(f.mae_ls_rad):.4f} | "
                     f"{np.degrees(f.mae_refined_rad):.4f} | {np.degrees(f.rms_refined_rad):.4f} | "
                     f"{f.vaf_pct:.3f} | {f.evaluations} |")
    lines += ["", "| bladder | VAF [%] | RMS [kPa] |", "|---|---|---|"]
    for p in result.pressures:
        lines.append(f"| {p.bladder} | {p.vaf_pct:.3f} | {p.rms_kpa:.3f} |")
    if spread:
        lines += ["", "## Spread over seeds (refined estimates)", "",
                  "| joint | parameter | mean | std | min | max | truth | worst error [%] |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in spread:
            lines.append(f"| {r['joint']} | {r['parameter']} | {_fmt(r['mean'])} | {_fmt(r['std'], 3)} | "
                         f"{_fmt(r['min'])} | {_fmt(r['max'])} | {_fmt(r['truth'])} | "
                         f"{_fmt(r['max_abs_rel_error_pct'], 3)} |")
    lines += ["", f"![forward simulation]({fit_png.name})", "", f"![pressure fit]({p_png.name})", ""]
    path = out / "sysid_report.md"
    return write_atomic(path, "\n".join(lines))


def write_per_joint_report(result, logs: dict[int, ExperimentLog], out_dir: str | Path, *,
                           truth: ArmParams | None = None, title: str = "System identification, per-joint forms",
                           notes: str = "") -> Path:
    """sysid_report.md and sysid_fit.png of a decoupled.PerJointSysidResult (one experiment per joint,
    logs: joint index -> log) into out_dir; with truth, each form's static rest error. Returns the .md path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    idx = sorted(logs)
    fig, axes = plt.subplots(len(idx), 1, figsize=(10, 2.0 * len(idx) + 0.6), squeeze=False)
    for r, i in enumerate(idx):
        ax, log = axes[r, 0], logs[i]
        ax.plot(log.t_s, np.degrees(log.q_rad[:, i]), "k", lw=1.2, label="measured")
        for c, (form, fits) in enumerate(result.fits.items()):
            fit = fits[r]
            ax.plot(log.t_s, np.degrees(fit.q_sim_refined), f"C{c}", lw=0.9, label=f"{form} (refined)")
        ax.set_ylabel(f"{result.nominal.joints[i].name}\n[deg]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t [s] (each joint's own experiment)")
    fig.tight_layout()
    fit_png = out / "sysid_fit.png"
    with atomic_path(fit_png) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    d = result.to_dict(truth)
    lines = [f"# {title}", "", notes, "", "## Estimates (the forms absorb gravity: not comparable with the preset)",
             "", "| form | joint | parameter | least squares | refined | preset value |", "|---|---|---|---|---|---|"]
    for row in d["estimates"]:
        lines.append(f"| {row['form']} | {row['joint']} | {row['parameter']} | {_fmt(row['least_squares'])} | "
                     f"{_fmt(row['refined'])} | {_fmt(row['nominal'])} |")
    lines += ["", "| form | joint | cond | angle MAE LS [deg] | angle MAE refined [deg] | RMS refined [deg] | "
              "VAF refined [%] |", "|---|---|---|---|---|---|---|"]
    for j in d["joints"]:
        lines.append(f"| {j['form']} | {j['joint']} | {j['cond']:.1f} | {j['mae_ls_deg']:.4f} | "
                     f"{j['mae_refined_deg']:.4f} | {j['rms_refined_deg']:.4f} | {j['vaf_pct']:.3f} |")
    lines += ["", "| bladder | VAF [%] | RMS [kPa] |", "|---|---|---|"]
    lines += [f"| {p['bladder']} | {p['vaf_pct']:.3f} | {p['rms_kpa']:.3f} |" for p in d["pressures"]]
    if "static_rest_error_deg" in d:
        goals = ", ".join(f"{g:g}" for g in d["static_rest_goals_deg"])
        lines += ["", f"## Static rest error on the true arm [deg], joint alone, goals {goals} deg", "",
                  "| form | joint | rest − goal [deg] |", "|---|---|---|"]
        for form, joints in d["static_rest_error_deg"].items():
            for name, errs in joints.items():
                lines.append(f"| {form} | {name} | {', '.join(f'{e:+.3f}' for e in errs)} |")
    lines += ["", f"![forward simulation]({fit_png.name})", ""]
    return write_atomic(out / "sysid_report.md", "\n".join(lines))
