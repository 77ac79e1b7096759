"""HardwarePlant: the simulated arm with the hardware actuator and structure (profile 'hardware').

The same public interface as plant.Plant (t_s, steps, q, v, p, x, command_kpa, payload_kg, model,
set_command, set_payload, attach/release_payload, acceleration, step, advance, limit_violations), so
robot.SimulatedRobot and the runner drive it unchanged; q, v, p are the NOMINAL joints' angles and
velocities and the bladder pressures (what a sensor on the joint would see). Extra, for the sensors and
the experiments: mocap_rotations (the true marker frames, misalignment included), ee_position_m (the
true end effector), q_full / v_full (hips and link bends included), opening (the spool openings held
over the last step), set_external_torque (tests and disturbances), hardware, trial_scales.

Each step evaluates terms.HardwareTerms.step: compiled into one CasADi function per payload mass
(backend 'casadi', default: the ABA with symmetric inertias, dynamics.casadi_aba(symmetric=True), built
for the host's instruction set, codegen host_isa) or in numpy with pinocchio.aba (backend 'pinocchio',
the reference; the two agree to 1e-11, tests/test_hardware_plant.py). Around it, per step in Python:
the actuation delay's command queue, the PID's sensor noise (drawn in blocks), and every
DriftParams.update_s the drift processes (drift.OuBank). Randomness (per-trial draws, drift, PID noise,
torque noise) derives from `seed`. step(n) runs BLOCK_STEPS steps per compiled call.

Stiffness: the arm's fastest mode depends on the pose (the damping of two joints whose axes nearly
align acts on almost no inertia: |λ| ≈ 2e5 1/s at shoulder abduction 90°, against ≈ 1.5e3 1/s at the
test poses), so a fixed RK4 step cannot be stable everywhere. Each step returns Shampine's stiffness
estimate ρ (integrate.rk4_step_stiffness); a step with dt·ρ > RK4_ACCEPT is redone from its start in
substeps of h with h·ρ ≈ RK4_TARGET (the held values — PID, spool, delay line, slip bases — stay those
of the step), and the next step starts with as many (stiff_steps, max_substeps count them). Where one
step suffices, which is everywhere but near such alignments, the step is one RK4 step of dt_s.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..errors import NonFiniteError, check_vector
from ..kinematics import EE_FRAME
from ..params import ArmParams
from ..plant import PlantBase
from ..pneumatics import ArmPneumatics
from ._ops import NUMPY
from .delay import CommandQueue
from .drift import OrnsteinUhlenbeck, OuBank
from .profile import HardwareParams, default_hardware
from .structure import build_true_model
from .terms import HardwareTerms

NOISE_BLOCK_STEPS = 1200  # PID sensor noise drawn this many steps at a time
OPT_LEVEL = "-O2"  # gcc level of the compiled step (-O2: ≈ 10 % faster than -O1, compiles ≈ 1.5x longer)
RK4_ACCEPT = 2.5  # a (sub)step of h is accepted while h·ρ <= this (RK4's real-axis bound is 2.785)
RK4_TARGET = 1.0  # substeps are chosen so that h·ρ is about this (accuracy of the fast modes)
MAX_SUBSTEPS = 4096
BLOCK_STEPS = 4  # plant steps per compiled call in step(n) (one 300 Hz control period at 1.2 kHz)


def resolve_hardware(params: ArmParams, hardware: HardwareParams | None) -> HardwareParams:
    """The hardware of a plant: the one given, else the arm's own (parameter file), else the defaults."""
    if hardware is not None:
        return hardware
    own = getattr(params, "hardware", None)
    return own if own is not None else default_hardware(params)


class HardwarePlant(PlantBase):
    """The simulated arm with its TRUE parameters and the hardware terms (module docstring).

    params: the true arm; config: a plant.PlantConfig with profile 'hardware' (its `hardware`, else
    params.hardware, else default_hardware(params)); x0 (nx,): nominal initial state [q, v, p] (hips and
    bends start at their static equilibrium); seed: int or numpy SeedSequence.
    """

    def __init__(self, params: ArmParams, config, *, x0: np.ndarray | None = None,
                 seed: int | np.random.SeedSequence = 0) -> None:
        self.params, self.config = params, config
        self.hardware = hw = resolve_hardware(params, config.hardware)
        self.pneumatics = ArmPneumatics(params)
        self.true = build_true_model(params, hw.base_sway, hw.link_compliance, hw.kinematic_errors)
        self._base_model = self.true.model
        self._model, self._data = self._base_model, self._base_model.createData()
        self._kin_data = self.true.kinematic_model.createData()
        self.terms = HardwareTerms(params, hw, self.true, config.dt_s)
        lay = self.terms.layout
        self._st, self._in = lay.state, lay.inputs
        self._nx = lay.nx
        self._xu = np.zeros(lay.nx + lay.nu)
        self._opening = np.zeros(self.terms.nb)
        n, nx_nom = params.n_joints, self.pneumatics.nx
        x = np.zeros(nx_nom) if x0 is None else check_vector("x0", x0, nx_nom)
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        rng_trial, rng_drift, self._rng_noise, self._rng_torque = (np.random.default_rng(s) for s in seq.spawn(4))
        self._init_drift(rng_trial, rng_drift)
        self._set_pressure_limits()
        self._supply = hw.valve.supply_kpa
        self._limits_in_supply = bool(np.all(self._p_lo >= 0.0) and np.all(self._p_hi <= self._supply))
        self._queue = CommandQueue(self.terms.actuation_steps)
        self._external = np.zeros(self.terms.nq)
        self._noise_block, self._noise_pos = None, NOISE_BLOCK_STEPS
        self._steps = 0
        self._payload_kg = 0.0
        self._compiled: dict[float, tuple] = {}
        self._fast = config.backend == "casadi"
        self._h_step = np.array([config.dt_s])
        self._h_sub = np.array([config.dt_s])
        self._y_sub = np.zeros(self.terms.ny)
        self._substeps = 1
        self._last_opening = np.zeros(self.terms.nb + 1)  # (a view of) the last step's [opening, ρ]
        self._cols = {name: slice(s.start - lay.nx, s.stop - lay.nx) for name, s in lay.inputs.items()}
        self.stiff_steps, self.max_substeps = 0, 1  # steps that needed RK4 substeps; the most one needed
        self.limit_violations = 0
        xu, idx = self._xu, self.terms.idx_nom
        q = np.zeros(self.terms.nq)
        q[idx] = x[:n]
        v = np.zeros(self.terms.nq)
        v[idx] = x[n:2 * n]
        xu[self._st["q"]], xu[self._st["v"]] = self._settled(q), v
        xu[self._st["p"]] = x[2 * n:]
        self._command = x[2 * n:].copy()
        xu[self._in["pd"]] = np.clip(self._command, 0.0, self._supply)
        self._write_drift()

    # ------------------------------------------------------------------ drift and trial variation
    def _init_drift(self, rng_trial: np.random.Generator, rng_drift: np.random.Generator) -> None:
        hw, t = self.hardware, self.terms
        d, sway = hw.drift, hw.base_sway
        dt_update = d.update_s if d else 0.01
        self._drift_every = max(1, int(round(dt_update / self.config.dt_s)))
        sig = d.trial_sigma if d else 0.0
        self._trial_g = 1.0 + (rng_trial.normal(0.0, sig, t.nb) if sig else np.zeros(t.nb))
        self._trial_k = 1.0 + (rng_trial.normal(0.0, sig, t.n) if sig else np.zeros(t.n))
        nh, nf = len(self.true.hip_idx), len(self.true.flex_idx)
        rest_sig = sway.rest_trial_sigma_rad if sway else 0.0
        self._trial_rest = np.concatenate([rng_trial.normal(0.0, rest_sig, nh) if rest_sig else np.zeros(nh),
                                           np.zeros(nf)])
        ou = lambda size, s, tau: OrnsteinUhlenbeck(rng_drift, size, s, tau, dt_update)  # noqa: E731
        sd, tau = (d.drift_sigma, d.drift_tau_s) if d else (0.0, 1.0)
        rest_sd, rest_tau = (sway.rest_drift_sigma_rad, sway.rest_drift_tau_s) if sway else (0.0, 1.0)
        # γ, k, rest: the order their first values are drawn in (and each update's normals)
        self._drift = OuBank([ou(t.nb, sd, tau), ou(t.n, sd, tau), ou(nh, rest_sd, rest_tau)])
        # the drifting inputs [sg, sk, rest] are contiguous in U: trial scales + drift, bends' rests fixed
        start = self.terms.layout.inputs["sg"].start
        self._trial_drift = np.concatenate([self._trial_g, self._trial_k, self._trial_rest[:nh]])
        self._drift_cols = slice(start, start + self._trial_drift.size)
        self._xu[start + self._trial_drift.size:self.terms.layout.inputs["text"].start] = self._trial_rest[nh:]

    def _write_drift(self) -> None:
        np.add(self._trial_drift, self._drift.value, out=self._xu[self._drift_cols])

    @property
    def trial_scales(self) -> dict[str, np.ndarray]:
        """The scales in force: 'gamma' (nb,), 'stiffness' (n,), 'rest_rad' (hips then bends)."""
        return {"gamma": self._xu[self._in["sg"]].copy(), "stiffness": self._xu[self._in["sk"]].copy(),
                "rest_rad": self._xu[self._in["rest"]].copy()}

    def _settled(self, q: np.ndarray) -> np.ndarray:
        """q with the hips and bends at their static equilibrium under gravity (fixed point)."""
        idx, k = self.terms.idx_x, self.terms.c.kx
        if not idx:
            return q
        q = q.copy()
        rest = self._trial_rest
        for _ in range(30):
            g = pin.computeGeneralizedGravity(self._model, self._data, q)
            q[idx] = rest - g[idx] / k
        return q

    # ------------------------------------------------------------------ read-only state
    @property
    def q(self) -> np.ndarray:
        return self._xu[self._st["q"]][self.terms.idx_nom]

    @property
    def v(self) -> np.ndarray:
        return self._xu[self._st["v"]][self.terms.idx_nom]

    @property
    def p(self) -> np.ndarray:
        return self._xu[self._st["p"]].copy()

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.q, self.v, self.p])

    @property
    def q_full(self) -> np.ndarray:
        """Angles of every true joint (nq,) [rad] (hips, nominal joints, bends: TrueModel indices)."""
        return self._xu[self._st["q"]].copy()

    @property
    def v_full(self) -> np.ndarray:
        return self._xu[self._st["v"]].copy()

    @property
    def opening(self) -> np.ndarray:
        """Spool openings (nb,) held over the last step (after the tube delay) [-]."""
        return self._opening.copy()

    # ------------------------------------------------------------------ inputs
    def set_command(self, u_kpa: np.ndarray) -> None:
        """Command bladder pressures u (nb,) [kPa]; the PID aims for them after the actuation delay."""
        u, inside = self._receive(u_kpa)
        # physically clipped to [0, supply] (nothing to clip for a command inside limits within that range)
        pd = u if inside and self._limits_in_supply else np.minimum(np.maximum(u, 0.0), self._supply)
        if self.terms.actuation_steps:
            self._queue.push(self._steps, pd)
        else:
            self._xu[self._in["pd"]] = pd

    def set_external_torque(self, tau_nm: np.ndarray) -> None:
        """A torque (n,) [N·m] on the nominal joints from now on (tests, disturbances)."""
        tau = check_vector("tau_nm", tau_nm, self.params.n_joints)
        self._external = np.zeros(self.terms.nq)
        self._external[self.terms.idx_nom] = tau
        self._xu[self._in["text"]] = self._external

    # ------------------------------------------------------------------ outputs for sensors / metrics
    def _kinematics(self):
        """Frame placements of the true geometry at the current state: (kinematic model, its data)."""
        model, data = self.true.kinematic_model, self._kin_data
        pin.framesForwardKinematics(model, data, self._xu[self._st["q"]])
        return model, data

    def mocap_rotations(self, frames) -> list[np.ndarray]:
        """World rotations (3, 3) of the marker frames on the named DH frames (misalignment included)."""
        model, data = self._kinematics()
        kin = self.hardware.kinematic_errors
        out = []
        for f in frames:
            rot = data.oMf[model.getFrameId(f)].rotation
            out.append(rot @ kin.marker_rotation(f) if kin is not None else rot.copy())
        return out

    def ee_position_m(self) -> np.ndarray:
        """The true end effector's world position (3,) [m] (base sway, bends and DH errors included)."""
        model, data = self._kinematics()
        return data.oMf[model.getFrameId(EE_FRAME)].translation.copy()

    def hysteresis_torque(self) -> np.ndarray:
        """The Maxwell-slip torque on the nominal joints now (n,) [N·m] (zeros without hysteresis)."""
        t = self.terms
        if not t.idx_h:
            return np.zeros(t.n)
        nh, zh = len(t.idx_h), self._xu[self._st["zh"]]
        tau = -sum(k * zh[j * nh:(j + 1) * nh] for j, k in enumerate(t.c.kh))
        return tau[:t.n]

    def acceleration(self) -> np.ndarray:
        """q̈ (n,) of the nominal joints at the current state [rad/s²] (no torque noise)."""
        t, xu = self.terms, self._xu
        q, v, p = xu[self._st["q"]], xu[self._st["v"]], xu[self._st["p"]]
        k = t.consts(NUMPY)
        from .fabric import stribeck_limit

        held = {"q0": q, "zh": xu[self._st["zh"]], "zf": xu[self._st["zf"]], "sg": xu[self._in["sg"]],
                "lim_f": stribeck_limit(v[t.idx_nom], k.tau_s, k.tau_c, k.vs, k.kf), "sk": xu[self._in["sk"]],
                "rest": xu[self._in["rest"]], "text": self._external}
        tau = t.torque(q, v, p, held, NUMPY, k)
        return pin.aba(self._model, self._data, q, v, tau)[t.idx_nom]

    # ------------------------------------------------------------------ dynamics
    def _compiled_step(self):
        """(main, sub) evaluators of the compiled step for the current payload: each a (buffer, keep,
        out) with inputs [xu, y, h]; main integrates xu's own [q, v, P] over dt_s, sub integrates the
        plant's substep buffer y over the substep h (terms.HardwareTerms.step)."""
        fun = self._compiled.get(self._payload_kg)
        if fun is None:
            import casadi as ca

            from ..codegen import compile_function
            from ..dynamics import casadi_aba
            from ._ops import CASADI

            aba = casadi_aba(self._model, symmetric=True)
            xu, y, h = ca.SX.sym("xu", self._xu.size), ca.SX.sym("y", self.terms.ny), ca.SX.sym("h")
            x1, opening, rho = self.terms.step(xu, aba, CASADI, y, h)
            step = ca.Function("hardware_step", [xu, y, h], [ca.vertcat(x1, opening, rho)])
            fn = compile_function(step, opt_level=OPT_LEVEL, host_isa=True).function
            # Buffer evaluation: the plant's own [X, U] array is the input (no copy per step).
            fun = (self._bind(fn, self._xu[:self.terms.ny], self._h_step),
                   self._bind(fn, self._y_sub, self._h_sub), self._block(fn, ca))
            self._compiled[self._payload_kg] = fun
        return fun

    def _block(self, fn, ca):
        """(buffer, keep, U, X, Y, bad) of BLOCK_STEPS compiled steps of dt_s in one call from xu's own
        state: U (BLOCK_STEPS, nu) each step's inputs, X (nx,) the state after the last step, Y (nb + 1,)
        the last step's opening and ρ, bad (1,) the number of steps with dt·ρ > RK4_ACCEPT (or not finite)."""
        nx, nu, ny = self._nx, self._xu.size - self._nx, self.terms.ny
        x0, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu, BLOCK_STEPS)
        x, bad, dt = x0, 0, self.config.dt_s
        for k in range(BLOCK_STEPS):
            out = fn(ca.vertcat(x, u[:, k]), x[:ny], dt)
            x, y = out[:nx], out[nx:]
            bad = bad + (1 - (y[-1] * dt <= RK4_ACCEPT))  # 1 where dt·ρ > RK4_ACCEPT or ρ is NaN
        blk = ca.Function("hardware_block", [x0, u], [x, y, bad])
        buf, keep = blk.buffer()
        arrays = (np.zeros((BLOCK_STEPS, nu)), np.zeros(nx), np.zeros(self.terms.nb + 1), np.zeros(1))
        buf.set_arg(0, memoryview(self._xu[:nx]))
        buf.set_arg(1, memoryview(arrays[0]))
        for i, a in enumerate(arrays[1:]):
            buf.set_res(i, memoryview(a))
        return (buf, (keep, blk), *arrays)

    def _bind(self, fn, y: np.ndarray, h: np.ndarray):
        buf, keep = fn.buffer()
        out = np.zeros(self._nx + self.terms.nb + 1)
        buf.set_arg(0, memoryview(self._xu))
        buf.set_arg(1, memoryview(y))
        buf.set_arg(2, memoryview(h))
        buf.set_res(0, memoryview(out))
        return buf, (keep, y, h, fn), out

    def _noise_rows(self) -> np.ndarray | None:
        """The block of PID sensor noise rows in use, refilled when used up (None: noise off)."""
        sigma = self.hardware.pid.sensor_noise_kpa
        if not sigma:
            return None
        if self._noise_pos >= NOISE_BLOCK_STEPS:
            self._noise_block = self._rng_noise.normal(0.0, sigma, (NOISE_BLOCK_STEPS, self.terms.nb))
            self._noise_pos = 0
        return self._noise_block

    def _evaluate(self, substep: bool, h: float) -> tuple[np.ndarray, float]:
        """(the step's output [X, opening, ρ], ρ·h) of one RK4 (sub)step: of xu's [q, v, P] over dt_s
        (substep False) or of the substep buffer over h."""
        if self._fast:
            main, sub, _ = self._compiled_step()
            buf, _, out = sub if substep else main
            if substep:
                self._h_sub[0] = h
            buf._eval()
        else:
            aba = lambda q, v, tau: pin.aba(self._model, self._data, q, v, tau)  # noqa: E731
            x1, opening, rho = self.terms.step(self._xu, aba, NUMPY, self._y_sub if substep else None,
                                               h if substep else None)
            out = np.concatenate([x1, opening, [rho]])
        return out, out[-1] * h

    def _advance(self) -> None:
        """One plant step from xu (inputs staged), in as many RK4 substeps as its stiffness needs.

        A (sub)step is accepted when h·ρ <= RK4_ACCEPT (ρ: its stiffness estimate, integrate.py); else
        the step is redone from its start in m = ⌈dt·ρ/RK4_TARGET⌉ substeps (at least twice as many as
        the rejected try), up to MAX_SUBSTEPS. The next step starts with the substeps this one needed,
        so a stiff stretch is not re-detected every step; where one substep suffices the step is exactly
        one RK4 step of dt_s."""
        dt, nx, ny = self.config.dt_s, self._nx, self.terms.ny
        m = self._substeps
        if m == 1:
            out, z = self._evaluate(False, dt)
            if z <= RK4_ACCEPT:
                self._accept(out, 1, z)
                return
            m = _substeps_for(z)
        while True:
            h, z_max = dt / m, 0.0
            self._y_sub[:] = self._xu[:ny]
            for _ in range(m):
                out, z = self._evaluate(True, h)
                if not z <= RK4_ACCEPT:
                    break
                z_max = max(z_max, z)
                self._y_sub[:] = out[:ny]
            else:
                self._accept(out, m, z_max * m)
                return
            if m >= MAX_SUBSTEPS:
                raise NonFiniteError(f"hardware plant state (stiff beyond {MAX_SUBSTEPS} RK4 substeps)",
                                     out[:nx])
            m = min(MAX_SUBSTEPS, max(2 * m, _substeps_for(z * m)))

    def _accept(self, out: np.ndarray, m: int, z_step: float) -> None:
        """Take the step's output; the next step's substeps from its stiffness z_step = dt·ρ."""
        nx = self._nx
        self._xu[:nx] = out[:nx]
        self._last_opening = out[nx:]
        self._substeps = 1 if z_step <= RK4_ACCEPT else _substeps_for(z_step)
        if m > 1:
            self.stiff_steps += 1
            self.max_substeps = max(self.max_substeps, m)

    def _stage_inputs(self, n: int, out: np.ndarray | None = None) -> np.ndarray:
        """The inputs U (n, nu) of the next n steps (the due commands, the PID's noise, the torque noise,
        the drift), drawn in the order step-by-step stepping draws them, written into out (n, nu) when
        given; the plant's input part of xu is left as the first row's predecessor (the caller writes
        each row before its step)."""
        nx, col = self._nx, self._cols
        steps = self._steps
        u = np.empty((n, self._xu.size - nx)) if out is None else out
        u[:] = self._xu[nx:]
        for due, value in self._queue.pop_before(steps + n):
            u[max(due - steps, 0):, col["pd"]] = value
        sigma = self.hardware.pid.sensor_noise_kpa
        if sigma:
            row = 0
            while row < n:
                self._noise_rows()
                take = min(n - row, NOISE_BLOCK_STEPS - self._noise_pos)
                u[row:row + take, col["noise"]] = self._noise_block[self._noise_pos:self._noise_pos + take]
                self._noise_pos += take
                row += take
        sigma_t = self.config.torque_noise_nm
        if sigma_t > 0.0:
            nom = np.asarray(self.terms.idx_nom) + col["text"].start
            u[:, col["text"]] = self._external
            u[:, nom] += self._rng_torque.normal(0.0, sigma_t, (n, nom.size))
        every, cols = self._drift_every, self._drift_cols
        first = -(-max(steps, 1) // every) * every
        for s in range(first, steps + n, every):
            self._drift.step()
            self._write_drift()
            u[s - steps:, cols.start - nx:cols.stop - nx] = self._xu[cols]
        return u

    def step(self, n_steps: int = 1) -> None:
        """Advance n_steps plant steps (per step: the due command, the PID's noise, the drift, one step);
        BLOCK_STEPS at a time in one compiled call while no step needs substeps."""
        xu, nx = self._xu, self._nx
        if n_steps <= 0:
            return
        done = 0
        if self._fast and n_steps >= BLOCK_STEPS:
            buf, _, ub, x_end, y_end, bad = self._compiled_step()[2]
            # one block (a control period at the default rates): staged straight into the block's input
            u = self._stage_inputs(n_steps, ub if n_steps == BLOCK_STEPS else None)
            while n_steps - done >= BLOCK_STEPS and self._substeps == 1:
                if u is not ub:
                    ub[:] = u[done:done + BLOCK_STEPS]
                buf._eval()
                if bad[0]:
                    break  # a step of the block needs substeps: done step by step below
                xu[:nx], xu[nx:] = x_end, ub[-1]
                self._last_opening = y_end
                done += BLOCK_STEPS
                self._steps += BLOCK_STEPS
        else:
            u = self._stage_inputs(n_steps)
        for i in range(done, n_steps):
            xu[nx:] = u[i]
            self._advance()
            self._steps += 1
        self._opening = self._last_opening[:self.terms.nb].copy()
        # (no finiteness check here: every accepted step had a finite stiffness estimate, which is not
        # finite where its [q, v, P] is not; the rest of X follows from finite, validated inputs)


def _substeps_for(z: float) -> int:
    """Substeps that bring a step of stiffness z = dt·ρ to RK4_TARGET (8 when z is not finite)."""
    return int(math.ceil(z / RK4_TARGET)) if math.isfinite(z) else 8
