"""CPU time per tick phase of the wall-clock loop's work, measured in simulated time (deterministic, so two
checkouts can be compared tick for tick on a loaded machine).

The realtime experiment's controller (split phases: the preparation runs right after each send, as
ZmqRobot's after_send runs it) and estimator (compiled mocap fit) on a SimulatedRobot, its goals and the
default supervisor; every phase timed with time.thread_time (the thread's CPU, which the machine's load
changes much less than wall time). The estimator fuses everything at the tick here (no early fusion): its
figure is the work, wherever the wall-clock loop does it. The plant's own steps are not counted.

    python -m benchmarks.tick_cpu --controller nmpc-rti --duration 5
    python -m benchmarks.tick_cpu --tree /path/to/other/checkout ...   # that checkout's nmpc_arm instead

Prints one JSON line: per phase [median, p99] µs over the ticks after the first 30 (estimator, controller_step
(the feedback), prepare, supervisor, commanded, record_tick, poll, tick_work = the tick without its wait),
the load average, and u_sum (the sum of every command: equal between checkouts whose commands are equal).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time


def _use_tree(tree: str) -> None:
    """Import nmpc_arm from the checkout at tree instead of the installed (editable) one."""
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
    sys.path.insert(0, os.path.abspath(tree))


def measure(controller: str, duration_s: float, plant: str = "ideal", skip: int = 30) -> dict:
    import numpy as np

    import nmpc_arm
    import nmpc_arm.logbuffer as logbuffer
    import nmpc_arm.runner as runner
    import nmpc_arm.safety as safety
    from nmpc_arm.actuator.profile import with_profile
    from nmpc_arm.control.phases import split_phases
    from nmpc_arm.experiments.realtime import RealtimeConfig, _estimator, build_controller, goal_schedule
    from nmpc_arm.models import controller_models
    from nmpc_arm.params import resolve_params
    from nmpc_arm.plant import robot_plant_config
    from nmpc_arm.robot import SimulatedRobot

    true = with_profile(resolve_params("king_louie_arm"), plant)
    models = controller_models("identified", true)
    dt = 1.0 / 300.0
    wrapped, prepare = split_phases(build_controller(controller, models, dt))
    est = _estimator(true, models, "compiled")
    clock, rec = time.thread_time, {}

    def timed(key, fn):
        out = rec.setdefault(key, [])

        def run(*a, **k):
            c0 = clock()
            r = fn(*a, **k)
            out.append(clock() - c0)
            return r
        return run

    if prepare is not None:
        prepare = timed("prepare", prepare)

    class Robot(SimulatedRobot):
        def send_command(self, u_kpa) -> None:
            super().send_command(u_kpa)
            if prepare is not None:
                prepare()

    robot = Robot(true, robot_plant_config(true), None, 0)
    est.update = timed("estimator", est.update)
    wrapped.step = timed("controller_step", wrapped.step)
    patched = [(safety.Supervisor, "check", "supervisor"), (safety.Supervisor, "commanded", "commanded"),
               (logbuffer.LogBuffer, "record_tick", "record_tick"), (runner._TickLoop, "poll", "poll"),
               (runner._TickLoop, "tick", "_tick"), (runner._TickLoop, "wait_for_next_tick", "_wait")]
    saved = [(cls, name, getattr(cls, name)) for cls, name, _ in patched]
    for cls, name, key in patched:
        setattr(cls, name, timed(key, getattr(cls, name)))
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        log = runner.run_robot_loop(robot, wrapped, goal_schedule(RealtimeConfig(controller=controller,
                                                                                 duration_s=duration_s)),
                                    duration_s, estimator=est, period_s=dt)
    finally:
        gc.enable()
        gc.unfreeze()
        for cls, name, fn in saved:
            setattr(cls, name, fn)
    rec["tick_work"] = list(np.asarray(rec.pop("_tick")) - np.asarray(rec.pop("_wait")))
    out = {"tree": os.path.dirname(os.path.dirname(nmpc_arm.__file__)), "controller": controller, "plant": plant,
           "load": os.getloadavg()[0], "ticks": len(rec["tick_work"])}
    for key, values in rec.items():
        a = 1e6 * np.asarray(values[skip:])
        out[key] = [round(float(np.median(a)), 1), round(float(np.percentile(a, 99)), 1)] if a.size else None
    out["u_sum"] = float(np.sum(log["u_cmd_kpa"]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="nmpc-rti")
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds [%(default)s]")
    p.add_argument("--plant", default="ideal", choices=("ideal", "hardware"))
    p.add_argument("--tree", default=None, help="a checkout whose nmpc_arm to measure [the installed one]")
    args = p.parse_args(argv)
    if args.tree:
        _use_tree(args.tree)
    print(json.dumps(measure(args.controller, args.duration, args.plant)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
