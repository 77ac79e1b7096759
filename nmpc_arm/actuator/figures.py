"""The figures of docs/model.md ('The hardware profile'): one per effect, from the plant itself.

- hardware_hysteresis_loop.png: (a) the plant's Maxwell-slip elements along ±12° at two rates (the same
  loop: rate-independent); (b) the grub's quasi-static torque–angle loop under a slowly cycled
  differential pressure (hysteresis, friction, co-contraction and the angle-dependent gain together)
  against the model's k_s(q)·q.
- hardware_pressure_motion.png: a 20 → 80 kPa step of bladder 0, the joint free (it swings 40°: the opening
  bladder 0 lags, the squeezed bladder 1 is pumped up) and locked in a force-sensor rig (as in the
  paper's Fig. 5(a)), against the first-order model Ṗ = −α·P + α·Pd at the PID's small-step α.
- hardware_pressure_saturated.png: full steps 0 → 117.2 → 0 kPa (locked): the valve saturates (ISO 6358 flow
  from the 172.4 kPa supply; venting slows near atmosphere), against the first-order model.
Written by `python -m nmpc_arm.actuator.figures DIR` (docs/figures is the committed copy).
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..params import ArmParams, grub
from ..plant import PlantConfig, make_plant
from .profile import HardwareParams, default_hardware

LOCKED_STIFFNESS_NM_PER_RAD = 1e4  # a force-sensor rig: 10 N·m moves the joint by 1 mrad


def _locked(params: ArmParams) -> ArmParams:
    j = params.joints[0]
    return params.with_joints([replace(j, k_stiff_nm_per_rad=LOCKED_STIFFNESS_NM_PER_RAD,
                                       k_stiff_quad_nm_per_rad3=0.0)])


def pressure_response(params: ArmParams, hw: HardwareParams, p_start: tuple[float, float],
                      commands: list[tuple[float, tuple[float, float]]], seconds: float, locked: bool = False):
    """Bladder pressures (N, 2) [kPa] and angle (N,) [rad] of a one-joint arm at rest at p_start, given
    (time [s], (Pd0, Pd1)) commands; also the first-order model's (N, 2) response to the same commands, at
    the α the PID is tuned to on a small step (bandwidth_scale·α).
    Returns (t (N,) [s], p, q, p_model)."""
    arm = _locked(params) if locked else params
    plant = make_plant(arm, PlantConfig(profile="hardware", hardware=hw),
                       x0=np.array([0.0, 0.0, *p_start]), seed=0)
    steps = int(round(seconds / plant.config.dt_s))
    dt, alpha = plant.config.dt_s, hw.pid.bandwidth_scale * arm.joints[0].alpha_per_s  # the PID's small-step α
    pend = sorted(commands)
    t, p, q, pm = [], [], [], []
    pd, model = np.array(p_start, float), np.array(p_start, float)
    for k in range(steps):
        while pend and pend[0][0] <= k * dt + 1e-12:
            pd = np.array(pend.pop(0)[1], float)
            plant.set_command(pd)
        plant.step(1)
        model = pd + (model - pd) * math.exp(-alpha * dt)  # exact first order (β = α)
        t.append((k + 1) * dt), p.append(plant.p), q.append(plant.q[0]), pm.append(model.copy())
    return np.array(t), np.array(p), np.array(q), np.array(pm)


def hysteresis_operator(params: ArmParams, hw: HardwareParams, amplitude_rad: float, samples: int,
                        cycles: int = 2):
    """(q, Maxwell-slip torque [N·m]) of the plant's own elements (HardwareTerms of a one-joint arm) along
    q = amplitude·sin, sampled `samples` times per cycle (the update the plant applies each step)."""
    from .fabric import slip
    from .structure import build_true_model
    from .terms import HardwareTerms

    terms = HardwareTerms(params, hw, build_true_model(params), PlantConfig().dt_s)
    k = [float(kh[0]) for kh in terms.c.kh]
    z, q_prev, qs, taus = np.zeros(len(k)), 0.0, [], []
    for q in amplitude_rad * np.sin(np.linspace(0.0, 2 * np.pi * cycles, samples * cycles + 1)):
        z = slip(z, q - q_prev, np.asarray(terms.c.yh))
        q_prev = q
        qs.append(q), taus.append(-float(np.dot(k, z)))
    return np.array(qs), np.array(taus)


def quasi_static_cycle(params: ArmParams, hw: HardwareParams, period_s: float = 150.0, dp_kpa: float = 60.0,
                       mean_kpa: float = 50.0):
    """(bladder torque γ0·P0 − γ1·P1 [N·m], angle [rad]) of a one-joint arm whose differential pressure
    is cycled ±dp_kpa around mean_kpa once over period_s [s] (slowly: the static torque–angle loop)."""
    plant = make_plant(params, PlantConfig(profile="hardware", hardware=hw),
                       x0=np.array([0.0, 0.0, mean_kpa, mean_kpa]), seed=0)
    j = params.joints[0]
    per_tick = 4
    ticks = int(round(period_s / (per_tick * plant.config.dt_s)))
    torque, q = [], []
    for k in range(ticks + ticks // 4):
        d = 0.5 * dp_kpa * math.sin(2 * math.pi * k / ticks)
        plant.set_command(np.array([mean_kpa + d, mean_kpa - d]))
        plant.step(per_tick)
        torque.append(j.gamma0_nm_per_kpa * plant.p[0] - j.gamma1_nm_per_kpa * plant.p[1]), q.append(plant.q[0])
    return np.array(torque), np.array(q)


def write_figures(out_dir: str | Path, params: ArmParams | None = None) -> list[Path]:
    """The three PNG files (module docstring) for the grub (or a one-joint `params`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = grub() if params is None else params
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    hw = default_hardware(params).without("drift")
    hw = replace(hw, pid=replace(hw.pid, sensor_noise_kpa=0.0))
    paths = []

    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2))
    for samples, style in ((1200, "-"), (120, "--")):
        q, tau = hysteresis_operator(params, hw, math.radians(12.0), samples)
        half = len(q) // 2
        axes[0].plot(np.degrees(q[half:]), tau[half:], style, label=f"{samples} samples per cycle")
    axes[0].set(xlabel="joint angle [deg]", ylabel="hysteresis torque [N·m]",
                title="(a) the plant's Maxwell-slip elements, ±12° at two rates")
    torque, q = quasi_static_cycle(params, hw)
    axes[1].plot(np.degrees(q), torque, label="hardware plant (150 s cycle: damping < 0.1 N·m)")
    qq = np.linspace(q.min(), q.max(), 100)
    j, model = params.joints[0], params.model()
    data = model.createData()
    gravity = np.array([pin.computeGeneralizedGravity(model, data, np.array([x]))[0] for x in qq])
    axes[1].plot(np.degrees(qq), j.stiffness_nm_per_rad(qq) * qq + gravity, "k--", lw=1,
                 label="controllers' model: k_s(q)·q + g(q)")
    axes[1].set(xlabel="joint angle [deg]", ylabel="bladder torque γ0·P0 − γ1·P1 [N·m]",
                title="(b) grub, differential pressure ±30 kPa around 50 kPa")
    for ax in axes:
        ax.grid(alpha=0.3), ax.legend(fontsize=8)
    paths.append(_save(plt, fig, out / "hardware_hysteresis_loop.png"))

    fig, axes = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True)
    for ax, locked in zip(axes, (False, True), strict=True):
        t, p, q, pm = pressure_response(params, hw, (20.0, 20.0), [(0.1, (80.0, 20.0))], 1.6, locked)
        ax.plot(t, p[:, 0], label="P0 (hardware)"), ax.plot(t, p[:, 1], label="P1 (hardware)")
        ax.plot(t, pm[:, 0], "k--", lw=1, label="first-order model")
        ax2 = ax.twinx()
        ax2.plot(t, np.degrees(q), color="0.6", lw=1), ax2.set_ylabel("angle [deg]", color="0.4")
        ax.set(ylabel="pressure [kPa]", title="joint locked (force-sensor rig)" if locked else "joint free")
        ax.grid(alpha=0.3), ax.legend(loc="center right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    paths.append(_save(plt, fig, out / "hardware_pressure_motion.png"))

    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    t, p, _, pm = pressure_response(params, hw, (0.0, 0.0), [(0.1, (117.2, 0.0)), (1.1, (0.0, 0.0))], 2.2, True)
    ax.plot(t, p[:, 0], label="P0 (hardware, valve saturated)"), ax.plot(t, pm[:, 0], "k--", lw=1,
                                                                       label="first-order model")
    ax.set(xlabel="time [s]", ylabel="pressure [kPa]", title="full steps 0 → 117.2 → 0 kPa (joint locked)")
    ax.grid(alpha=0.3), ax.legend()
    paths.append(_save(plt, fig, out / "hardware_pressure_saturated.png"))
    return paths


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    for path in write_figures(sys.argv[1] if len(sys.argv) > 1 else "docs/figures"):
        print(path)
