"""The simulated robot: rigid-body arm (Pinocchio ABA), pneumatic torques, inner pressure loop, payload.

State x = [q (n), v (n), p (2·na)] [rad, rad/s, kPa] (layout of nmpc_arm.pneumatics). Each plant step
of dt_s [s] (default 1/1200 s: four steps per 1/300 s control period):
  1. the pressure PIDs (pressure_loop.PressureLoop) read the bladder pressures and set the valves;
  2. the coupled ODE  M(q)·q̈ + C(q, q̇)·q̇ + g(q) = τ(q, q̇, p) + τ_dist,  dp/dt = valve flow,
     with τ from pneumatics.ArmPneumatics.torque (the one pneumatic model), q̈ from pinocchio.aba,
     is integrated over dt_s with the valve openings held: classical RK4 for [q, q̇], fed with the
     pressures at the stage times from an explicit-midpoint step of the (q-independent, slow:
     |∂ṗ/∂p| ≲ 70 1/s, local error < 1e-6 kPa) pressure ODE.

Backends (PlantConfig.backend): 'pinocchio' evaluates the step above in Python with pinocchio.aba (the
reference); 'casadi' (default) evaluates the very same step — the same _integrate, the same valve law
(pressure_loop ArrayOps), the same ArmPneumatics torque — symbolically with dynamics.casadi_aba of the
same Pinocchio model, compiled once per payload mass (codegen cache) and called through a bound buffer.
They agree to 1e-12 (tests/test_plant.py); the casadi step is ≈ 3× faster (whole arm ≈ 30× real time).

Integrator check: the stiffest mode of King Louie's linearised mechanics (the wrist's damping mode,
k_d/I ≈ 380 1/s decoupled, ≈ 650 1/s with the coupled inertia) gives |λ|·dt ≈ 0.54 at 1/1200 s,
inside RK4's real-axis stability bound of 2.785 with margin; tests/test_plant.py checks step halving
(< 1e-7 rad over 0.5 s) and energy conservation (4e-8 J drift over 1 s).

Commanded pressures outside the joints' [p_min, p_max] are a controller fault: they are counted in
``limit_violations`` and clipped physically to [atmosphere, supply] by the valve; NaN/inf or wrong
shapes raise. A payload is a point mass at the 'ee' frame (kinematics.with_payload).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .errors import NonFiniteError, ParameterError, check_vector
from .integrate import concat, rk4_step
from .kinematics import with_payload
from .params import ArmParams
from .pneumatics import ArmPneumatics
from .pressure_loop import PressureLoop, PressureLoopConfig

PLANT_BACKENDS = ("casadi", "pinocchio")
_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class PlantConfig:
    """dt_s: plant step [s] (≥ 1 kHz); pressure_loop: valve and PID settings;
    torque_noise_nm: std of a white disturbance torque on every joint, drawn once per step [N·m];
    backend: 'pinocchio' steps with pinocchio.aba from Python (the reference); 'casadi' evaluates the
    same step — ArmPneumatics torque, the same valve law, the ABA of the same Pinocchio model written in
    CasADi (dynamics.casadi_aba, checked against pinocchio.aba) — as one compiled function (about 4×
    faster; falls back to 'pinocchio' for a PID with memory, ki or kd > 0).
    profile: 'ideal' (this Plant) or 'hardware' (actuator.HardwarePlant: physical pneumatics, fabric,
    drift, delays, structure; build either with make_plant); hardware: its actuator.HardwareParams
    (None: the arm's own [hardware] table, else actuator.default_hardware)."""

    dt_s: float = 1.0 / 1200.0
    pressure_loop: PressureLoopConfig = field(default_factory=PressureLoopConfig)
    torque_noise_nm: float = 0.0
    backend: str = "casadi"
    profile: str = "ideal"
    hardware: object | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt_s) and 0.0 < self.dt_s <= 1e-3):
            raise ParameterError("dt_s", self.dt_s, "0 < dt_s <= 1e-3 s (the plant runs at >= 1 kHz)", "PlantConfig")
        if not (math.isfinite(self.torque_noise_nm) and self.torque_noise_nm >= 0.0):
            raise ParameterError("torque_noise_nm", self.torque_noise_nm, "finite and >= 0", "PlantConfig")
        if self.backend not in PLANT_BACKENDS:
            raise ParameterError("backend", self.backend, f"one of {PLANT_BACKENDS}", "PlantConfig")
        if not isinstance(self.pressure_loop, PressureLoopConfig):
            raise ParameterError("pressure_loop", self.pressure_loop, "a PressureLoopConfig", "PlantConfig")
        from .actuator.profile import HardwareParams, check_profile

        check_profile(self.profile)
        if self.hardware is not None and not isinstance(self.hardware, HardwareParams):
            raise ParameterError("hardware", self.hardware, "an actuator.HardwareParams or None", "PlantConfig")




class PlantBase:
    """What every plant profile shares: the step clock, the command bookkeeping, the payload verbs.

    A subclass sets config (dt_s), pneumatics, _base_model, _model, _data, _payload_kg, _command, _steps
    and limit_violations, calls _set_pressure_limits() and implements step(n_steps)."""

    @property
    def t_s(self) -> float:
        """Simulated time [s] (step count × dt, no accumulated rounding)."""
        return self._steps * self.config.dt_s

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def command_kpa(self) -> np.ndarray:
        """The command in force (as sent, before the valve's physical clipping) (2·na,) [kPa]."""
        return self._command.copy()

    @property
    def payload_kg(self) -> float:
        return self._payload_kg

    @property
    def model(self) -> pin.Model:
        """A copy of the current Pinocchio model (payload included)."""
        return self._model.copy()

    def _set_pressure_limits(self) -> None:
        """_p_lo, _p_hi (nu,) [kPa] from the pneumatics, and the bounds _receive counts violations of."""
        self._nu = self.pneumatics.nu
        self._p_lo, self._p_hi = self.pneumatics.pressure_limits_kpa()
        self._lo_tol, self._hi_tol = self._p_lo - 1e-9, self._p_hi + 1e-9

    def _receive(self, u_kpa: np.ndarray) -> tuple[np.ndarray, bool]:
        """(u, inside): a command u (2·na,) [kPa] checked, counted against the limits and kept as the one
        sent; inside: every entry in [p_min, p_max] (then finite, and no violation to count)."""
        nu = self._nu
        if type(u_kpa) is np.ndarray and u_kpa.dtype == _F64 and u_kpa.shape == (nu,):  # the common case
            u = u_kpa.copy()
            if np.count_nonzero(np.logical_and(np.greater_equal(u, self._p_lo), np.less_equal(u, self._p_hi))) == nu:
                self._command = u
                return u, True
        u = check_vector("u_kpa", u_kpa, nu)
        self.limit_violations += int(np.count_nonzero(np.less(u, self._lo_tol))
                                     + np.count_nonzero(np.greater(u, self._hi_tol)))
        self._command = u
        return u, False

    def set_payload(self, mass_kg: float) -> None:
        """Carry a point mass [kg] at the 'ee' frame (0 releases it)."""
        m = float(mass_kg)
        if not (math.isfinite(m) and m >= 0.0):
            raise ParameterError("mass_kg", mass_kg, "finite and >= 0", "Plant.set_payload")
        self._model = with_payload(self._base_model, m) if m > 0.0 else self._base_model
        self._data = self._model.createData()
        self._payload_kg = m

    def attach_payload(self, mass_kg: float) -> None:
        """Grip a point mass [kg] at the 'ee' frame (replaces any payload held)."""
        self.set_payload(mass_kg)

    def release_payload(self) -> None:
        self.set_payload(0.0)

    def advance(self, duration_s: float) -> None:
        """Advance by duration_s [s], rounded to whole plant steps."""
        self.step(int(round(duration_s / self.config.dt_s)))


class Plant(PlantBase):
    """The simulated arm with its TRUE parameters.

    params: the true arm; x0 (nx,): initial state (default: at rest, q = 0, p = 0); the initial
    command equals the initial pressures (which the loop then holds). seed: for the optional
    disturbance torque (numpy Generator). Read-only views: t_s, x, q, v, p, command_kpa.
    """

    def __init__(
        self,
        params: ArmParams,
        config: PlantConfig | None = None,
        *,
        x0: np.ndarray | None = None,
        seed: int | np.random.SeedSequence = 0,
    ) -> None:
        self.params = params
        self.config = config if config is not None else PlantConfig()
        if self.config.profile != "ideal":
            raise ParameterError("profile", self.config.profile, "'ideal' for Plant (make_plant builds any profile)",
                                 "Plant")
        self.pneumatics = ArmPneumatics(params)
        n, nx = params.n_joints, self.pneumatics.nx
        x = np.zeros(nx) if x0 is None else check_vector("x0", x0, nx)
        self._q, self._v, self._p = x[:n].copy(), x[n : 2 * n].copy(), x[2 * n :].copy()
        self._base_model = params.model()  # shared, not edited: a payload works on a copy
        self._model = self._base_model
        self._data = self._model.createData()
        self._payload_kg = 0.0
        self.loop = PressureLoop(params, self.config.pressure_loop)
        self._pd = self.loop.setpoint(self._p.copy())
        self._command = self._p.copy()
        self._set_pressure_limits()
        self._rng = np.random.default_rng(seed)
        self._steps = 0
        self._fast_steps: dict[float, object] = {}  # payload mass -> compiled step function
        self._use_fast = self.config.backend == "casadi" and self.loop.stateless
        self.limit_violations = 0  # command entries outside [p_min, p_max] received so far

    # ------------------------------------------------------------------ read-only state
    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def v(self) -> np.ndarray:
        return self._v.copy()

    @property
    def p(self) -> np.ndarray:
        return self._p.copy()

    @property
    def x(self) -> np.ndarray:
        """[q, v, p] (nx,)."""
        return np.concatenate([self._q, self._v, self._p])

    # ------------------------------------------------------------------ inputs
    def set_command(self, u_kpa: np.ndarray) -> None:
        """Command bladder pressures u (2·na,) [kPa], held until the next call."""
        self._pd = self.loop.setpoint(self._receive(u_kpa)[0])

    # ------------------------------------------------------------------ dynamics
    def _accel(self, q: np.ndarray, v: np.ndarray, p: np.ndarray, tau_dist: np.ndarray | None) -> np.ndarray:
        tau = self.pneumatics.torque(q, v, p)
        if tau_dist is not None:
            tau = tau + tau_dist
        return pin.aba(self._model, self._data, q, v, tau)

    def acceleration(self) -> np.ndarray:
        """q̈ (n,) [rad/s²] at the current state (no disturbance)."""
        return self._accel(self._q, self._v, self._p, None)

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q) (n,) [N·m] of the current model (payload included)."""
        return pin.computeGeneralizedGravity(self._model, self._data, np.asarray(q, dtype=float)).copy()

    def _integrate(self, q, v, p, coeffs, td, accel, rate):
        """One step of dt_s from (q, v, p) with the valve held (rate coefficients `coeffs`): the
        pressures by explicit midpoint (independent of q, v; |dṗ/dp|·dt < 0.1), the mechanics [q, v] by
        classical RK4 (integrate.rk4_step) with the pressures at the stage times. Numpy or CasADi."""
        h, n = self.config.dt_s, self.params.n_joints
        pm = p + 0.5 * h * rate(p, *coeffs)
        pn = p + h * rate(pm, *coeffs)

        def mechanics(y, pp):
            return concat(y[n:], accel(y[:n], y[n:], pp, td))

        y = rk4_step(mechanics, concat(q, v), h, stage_args=((p,), (pm,), (pn,)))
        return y[:n], y[n:], pn

    def _fast_step(self):
        """The compiled CasADi plant step for the current payload: [q, v, p, pd, td] -> [q, v, p, opening]."""
        fun = self._fast_steps.get(self._payload_kg)
        if fun is None:
            import casadi as ca

            from .codegen import compile_function
            from .dynamics import casadi_aba
            from .pressure_loop import CASADI_OPS

            n, nb = self.params.n_joints, self.pneumatics.nu
            aba = casadi_aba(self._model)
            xs = ca.SX.sym("x", 3 * n + 2 * nb)
            q, v, p, pd, td = (xs[:n], xs[n:2 * n], xs[2 * n:2 * n + nb], xs[2 * n + nb:2 * n + 2 * nb],
                               xs[2 * n + 2 * nb:])
            gain, c0, sign, opening = self.loop.stateless_update(p, pd, CASADI_OPS)

            def accel(qq, vv, pp, tt):
                return aba(qq, vv, self.pneumatics.torque(qq, vv, pp) + tt)

            def rate(pp, g, c, sg):
                return self.loop.rate_with(pp, g, c, sg, CASADI_OPS)

            q1, v1, p1 = self._integrate(q, v, p, (gain, c0, sign), td, accel, rate)
            step = ca.Function("plant_step", [xs], [ca.vertcat(q1, v1, p1, opening)])
            fun = compile_function(step, opt_level="-O1").function
            # Buffer evaluation: numpy arrays bound once, no conversion per call (~2 µs instead of ~30 µs).
            buf, keep = fun.buffer()
            x_in, x_out = np.zeros(3 * n + 2 * nb), np.zeros(2 * n + 2 * nb)
            buf.set_arg(0, memoryview(x_in))
            buf.set_res(0, memoryview(x_out))
            fun = (buf, keep, fun, x_in, x_out)
            self._fast_steps[self._payload_kg] = fun
        return fun

    def step(self, n_steps: int = 1) -> None:
        """Advance n_steps plant steps (RK4, valve openings held over each)."""
        h = self.config.dt_s
        loop = self.loop
        sigma = self.config.torque_noise_nm
        n, nb = self.params.n_joints, self.pneumatics.nu
        q, v, p = self._q, self._v, self._p
        if self._use_fast:
            buf, _, _, x_in, x_out = self._fast_step()
            x_in[:2 * n + nb] = np.concatenate((q, v, p))
            x_in[2 * n + nb:2 * n + 2 * nb] = self._pd
            x_in[2 * n + 2 * nb:] = 0.0
            for _ in range(n_steps):
                if sigma > 0.0:
                    x_in[2 * n + 2 * nb:] = self._rng.normal(0.0, sigma, n)
                buf._eval()
                x_in[:2 * n + nb] = x_out[:2 * n + nb]
                self._steps += 1
            q, v, p = x_in[:n], x_in[n:2 * n], x_in[2 * n:2 * n + nb]
            loop.opening = x_out[2 * n + nb:].copy()
        else:
            for _ in range(n_steps):
                coeffs = loop.update(p, self._pd, h)
                td = self._rng.normal(0.0, sigma, n) if sigma > 0.0 else None
                q, v, p = self._integrate(q, v, p, coeffs, td, self._accel, loop.rate_with)
                self._steps += 1
        self._q, self._v, self._p = q.copy(), v.copy(), p.copy()
        if not math.isfinite(float(np.sum(self._v)) + float(np.sum(self._q))):
            raise NonFiniteError("plant state", self.x)



def make_plant(params: ArmParams, config: PlantConfig | None = None, *, x0: np.ndarray | None = None,
               seed: int | np.random.SeedSequence = 0):
    """The plant of config.profile: Plant ('ideal') or actuator.HardwarePlant ('hardware')."""
    config = config if config is not None else PlantConfig()
    if config.profile == "hardware":
        from .actuator.hardware_plant import HardwarePlant

        return HardwarePlant(params, config, x0=x0, seed=seed)
    return Plant(params, config, x0=x0, seed=seed)


def robot_plant_config(params: ArmParams, period_s: float | None = None) -> PlantConfig:
    """The plant of the robot `params` describes (what an experiment runs on): profile 'hardware' with its
    [hardware] table when it has one (actuator.with_profile), else the ideal plant. period_s [s]: the
    controller period the plant must divide; where the default step (1/1200 s) does not, the step is
    period_s / ceil(period_s · 1200) (e.g. 1/2000 s for a 1 kHz controller)."""
    from .actuator.profile import profile_of

    step = PlantConfig.dt_s
    if period_s is not None:
        ratio = period_s / step
        if abs(ratio - round(ratio)) >= 1e-6 or ratio < 1.0 - 1e-9:
            step = period_s / math.ceil(ratio - 1e-9)
    if profile_of(params) == "hardware":
        return PlantConfig(dt_s=step, profile="hardware", hardware=params.hardware)
    return PlantConfig(dt_s=step)


def plant_realtime_factor(params: ArmParams, seconds: float = 2.0, config: PlantConfig | None = None,
                          clock: str = "wall") -> float:
    """Simulated seconds per second of the plant alone (config's profile), driven by a changing command.

    The command alternates every 1/300 s between two pressure sets inside the limits, as a
    controller's would; the first step (which compiles or loads the plant step) is not timed.
    clock: 'wall' (time.perf_counter) or 'cpu' (this process's CPU time, time.process_time: what an
    unloaded core would give on a shared machine). Returns seconds / elapsed time."""
    clocks = {"wall": time.perf_counter, "cpu": time.process_time}
    if clock not in clocks:
        raise ParameterError("clock", clock, f"one of {tuple(clocks)}", "plant_realtime_factor")
    plant = make_plant(params, config)
    lo, hi = plant.pneumatics.pressure_limits_kpa()
    u_a, u_b = lo + 0.3 * (hi - lo), lo + 0.6 * (hi - lo)
    per_tick = max(1, int(round((1.0 / 300.0) / plant.config.dt_s)))
    ticks = max(1, int(round(seconds / (per_tick * plant.config.dt_s))))
    plant.step(1)
    now = clocks[clock]
    start = now()
    for k in range(ticks):
        plant.set_command(u_a if k % 2 == 0 else u_b)
        plant.step(per_tick)
    return ticks * per_tick * plant.config.dt_s / (now() - start)


def realtime_factors(params: ArmParams, seconds: float = 2.0) -> dict[str, dict[str, float]]:
    """plant_realtime_factor of every profile on both clocks: {profile: {'wall': x, 'cpu': y}}."""
    from .actuator.profile import PLANT_PROFILES

    return {prof: {clock: plant_realtime_factor(params, seconds, PlantConfig(profile=prof), clock)
                   for clock in ("wall", "cpu")} for prof in PLANT_PROFILES}
