"""What every experiment shares: the arm's test poses, one closed-loop trial (TrialSpec, run_trial), the
solve-time statistics and step figures of a run, and the settled configuration of a goal.

Controllers come by name from control/registry.py, the controllers' model from nmpc_arm/models.py, the
estimator from estimation.default_estimator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..console import stdout_to_stderr
from ..control.base import Controller
from ..estimation import default_estimator
from ..params import ArmParams
from ..plant import robot_plant_config
from ..runlog import RunLog
from ..runner import DEFAULT_SUPERVISOR, GoalSchedule, PayloadEvent, RunConfig, run_closed_loop
from ..sensors import default_sensor_config
from ..statics import full_q, settled_configuration  # noqa: F401

# Test poses of King Louie's actuated joints (flexion, abduction, humeral rotation, elbow, wrist) [deg]:
# all reach forward and up in front of the robot, so gravity loads flexion and elbow.
ARM_POSES_DEG: dict[str, tuple[float, ...]] = {
    "pose1": (40.0, 15.0, 10.0, 50.0, 10.0),
    "pose2": (60.0, 25.0, -15.0, 35.0, 0.0),
    "pose3": (25.0, 35.0, 20.0, 70.0, -15.0),
}
MULTI_STEP_POSE_DEG = (45.0, 20.0, 15.0, 45.0, 15.0)
# When an experiment's commands reach the robot: 'auto' (the default) is 'solve_time' on the hardware plant
# (issue 12: timing as on hardware, after the controller's measured solve time and then the plant's own
# fixed actuation delay, actuator.delay) and 'none' on the ideal plant, whose runs stay a deterministic
# function of their seed (bit-identical across processes and machines; 'solve_time' runs vary with the load).
DEFAULT_COMMAND_DELAY = "auto"
HARDWARE_COMMAND_DELAY = "solve_time"
COMMAND_DELAY_CHOICES = ("auto", "none", "period", "solve_time")  # 'auto' + runner.COMMAND_DELAYS


def check_command_delay(value: str, where: str) -> str:
    """value if it is one of COMMAND_DELAY_CHOICES, else a ParameterError naming them."""
    if value not in COMMAND_DELAY_CHOICES:
        from ..errors import ParameterError

        raise ParameterError("command_delay", value, f"one of {COMMAND_DELAY_CHOICES}", where)
    return value


def command_delay_for(value: str, profile: str) -> str:
    """The runner's command delay (runner.COMMAND_DELAYS) of an experiment's choice on a plant profile:
    'auto' is HARDWARE_COMMAND_DELAY ('solve_time') on 'hardware', 'none' on 'ideal'; others as they are."""
    check_command_delay(value, "command_delay_for")
    if value != "auto":
        return value
    return HARDWARE_COMMAND_DELAY if profile == "hardware" else "none"


# `--controller-delay-ms auto`: the actuation delay the controllers compensate, on the hardware plant the
# robot's identified command→pressure delay plus one control period for the solve time (a command waits for
# its solve, 'solve_time'; a real-time controller finishes within its period); 0 on the ideal plant, which has
# no delay (its trials keep their ids). Not the default: every controller of an experiment gets it, and on the
# hardware plant it destabilises four-state on its ideal-plant fit (docs/realtime.md, "On the hardware plant").
AUTO_CONTROLLER_DELAY = "auto"


def identified_delay_s(true_params: ArmParams) -> float:
    """The command→pressure delay [s] of the robot true_params describes, identified from a pressure step
    (delay_id.plant_delay_fits: the median over the actuated joints' fits), as on hardware."""
    from ..delay_id import plant_delay_fits

    return float(np.median([f.delay_s for f in plant_delay_fits(true_params)]))


def resolve_controller_delay(value: float | str, true_params: ArmParams, dt_s: float | None = None) -> float:
    """The actuation delay [s] the controllers compensate for an experiment's choice: a number [s] as it is;
    AUTO_CONTROLLER_DELAY on the hardware plant identified_delay_s + dt_s (the control period [s], default
    settings.DT_CONTROL_S: the solve time's allowance), 0 on the ideal plant."""
    from ..actuator.profile import profile_of
    from ..control.settings import DT_CONTROL_S

    if value != AUTO_CONTROLLER_DELAY:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
            from ..errors import ParameterError

            raise ParameterError("controller_delay_s", value, f"a number >= 0 [s] or '{AUTO_CONTROLLER_DELAY}'",
                                 "resolve_controller_delay")
        return float(value)
    if profile_of(true_params) != "hardware":
        return 0.0
    return identified_delay_s(true_params) + (DT_CONTROL_S if dt_s is None else float(dt_s))


def controller_settings(delay_s: float) -> dict:
    """The controller settings of an experiment's study trials for a compensated actuation delay delay_s
    [s] (MpcSettings.delay_s, control/delay.py): none at 0, so undelayed trials keep their ids."""
    return {"delay_s": float(delay_s)} if delay_s else {}


def check_arm_poses(params: ArmParams, experiment: str) -> None:
    """Refuse an arm experiment on an arm whose actuated joints do not match the test poses (King Louie's
    five), e.g. `--params grub` (ParameterError naming both)."""
    na = len(next(iter(ARM_POSES_DEG.values())))
    if params.n_actuated != na:
        from ..errors import ParameterError

        raise ParameterError("params", f"{params.name} ({params.n_actuated} actuated joints)",
                             f"an arm with {na} actuated joints: the {experiment} poses are King Louie's "
                             "(e.g. --params king_louie_arm)", experiment)


def pose_rad(name_or_deg: str | Sequence[float]) -> np.ndarray:
    """A named pose of ARM_POSES_DEG (or a sequence in degrees) as radians (na,)."""
    values = ARM_POSES_DEG[name_or_deg] if isinstance(name_or_deg, str) else name_or_deg
    return np.radians(np.asarray(values, dtype=float))


@dataclass(frozen=True)
class TrialSpec:
    """One closed-loop trial: goals, duration_s [s], payload events, seed, real estimator or oracle, and when
    each command reaches the robot (command_delay: 'auto' or runner.COMMAND_DELAYS); plant_dt_s [s]: the
    plant's step (None: plant.robot_plant_config's for the controller's period; set it to run controllers of
    different rates on the same plant)."""

    goals: GoalSchedule
    duration_s: float
    payload_events: tuple[PayloadEvent, ...] = ()
    seed: int = 0
    oracle: bool = False
    plant_dt_s: float | None = None
    command_delay: str = DEFAULT_COMMAND_DELAY


def run_trial(true_params: ArmParams, controller: Controller, spec: TrialSpec,
              estimator_params: ArmParams | None = None) -> RunLog:
    """Run one trial on the plant of true_params (plant.robot_plant_config, its step dividing the controller's
    period: the 'hardware' profile when the robot has a hardware table, as `--plant hardware` gives it; else
    the ideal plant), each command applied as spec.command_delay says (default 'auto': after the controller's
    measured solve time on the hardware plant, as on hardware; at once on the ideal plant), under the safety
    supervisor (the runner's default; on the hardware plant its pressure check follows the valve model,
    safety.py), with a fresh
    estimator (controller reset by the runner); anything the solvers print on stdout goes to stderr, so
    stdout keeps only the result tables. The estimator (estimation.default_estimator for the plant's
    sensors) is built from estimator_params (default: models.estimator_model of the controller's own
    `params`, identified on the same plant profile: identified parameters in an experiment), never from
    true_params."""
    estimator = None
    plant = robot_plant_config(true_params, controller.dt_s)
    if spec.plant_dt_s is not None:
        plant = replace(plant, dt_s=float(spec.plant_dt_s))
    if not spec.oracle:
        if estimator_params is None:
            from ..models import estimator_model

            model = getattr(controller, "params", None)
            if model is None:
                from ..errors import ParameterError

                raise ParameterError("estimator_params", None, "the parameters the estimator is built from "
                                     f"(controller '{controller.name}' has no params)", "run_trial")
            estimator_params = estimator_model(model, plant.profile)
        estimator = default_estimator(estimator_params, default_sensor_config(true_params))
    delay = command_delay_for(spec.command_delay, plant.profile)
    with stdout_to_stderr():
        return run_closed_loop(true_params, controller, spec.goals,
                               RunConfig(duration_s=spec.duration_s, command_delay=delay, plant=plant,
                                         progress=False),
                               estimator=estimator, payload_events=spec.payload_events, seed=spec.seed,
                               supervisor=DEFAULT_SUPERVISOR)


def solve_time_stats(solve_times_s: np.ndarray) -> dict[str, float]:
    """mean_ms, median_ms, p99_ms, max_ms and steps of per-step solve times [s]."""
    s = 1e3 * np.asarray(solve_times_s, dtype=float).reshape(-1)
    if s.size == 0:
        return {"mean_ms": math.nan, "median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan, "steps": 0}
    return {"mean_ms": float(s.mean()), "median_ms": float(np.median(s)), "p99_ms": float(np.percentile(s, 99)),
            "max_ms": float(s.max()), "steps": int(s.size)}


def step_figures(t_s: np.ndarray, y: np.ndarray, y_start: float, y_goal: float) -> dict[str, float]:
    """rise_time_s, settling_time_s, overshoot_pct (nmpc_arm.metrics.step_metrics, 2 % band, 10–90 %)
    and steady_state_error of one step response (t from the command, y in the units of y_goal)."""
    from ..metrics import step_metrics

    m = step_metrics(t_s - t_s[0], y, y_start, y_goal)
    return {"rise_time_s": m.rise_time_s, "settling_time_s": m.settling_time_s,
            "overshoot_pct": m.overshoot_pct, "steady_state_error": m.steady_state_error}


