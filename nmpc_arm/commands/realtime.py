"""`nmpc-arm realtime`: a controller at a fixed rate against a robot in another process on the wall clock
(deadline misses, jitter, end-to-end latency), with the same experiment in simulated time alongside."""

from __future__ import annotations

import argparse

from ._common import add_experiment_parser

DEFAULT = ("nmpc-rti",)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_experiment_parser(sub, "realtime", "a controller against a robot process on the wall clock: deadline "
                              "misses, jitter, latency, control figures vs simulated time", run, DEFAULT,
                              command_delay=False)
    p.add_argument("--robot", metavar="ADDRESS", default=None,
                   help="readings address of a running robot (tcp://HOST:PORT) [start a robot-sim for each run]")
    p.add_argument("--rate", type=float, action="append", default=None,
                   help="controller rate [Hz] (repeat for several runs) [300]")
    p.add_argument("--rate-hz", type=float, nargs="+", default=None, metavar="HZ",
                   help="a rate sweep: one run per rate [Hz] and controller; the table ends with the highest "
                        "rate each controller held with <= 0.1 %% deadline misses (with --rate: both lists)")
    p.add_argument("--duration", type=float, default=None, help="seconds per run [20; --full: 60]")
    p.add_argument("--segment", type=float, default=5.0, help="seconds each goal pose is held [%(default)s]")
    p.add_argument("--phase-ms", type=float, default=0.15,
                   help="ticks this long after the robot's sensor grid [ms] [%(default)s]")
    p.add_argument("--no-sim", action="store_true", help="skip the simulated-time run")
    p.add_argument("--mocap-fit", choices=("compiled", "lm"), default="compiled",
                   help="the motion-capture fit of the estimator, in both runs [%(default)s]")
    p.add_argument("--no-early-fusion", action="store_true",
                   help="fuse readings at the tick instead of while waiting for it")
    p.add_argument("--no-pin", action="store_true", help="do not pin robot-sim and the controller to two cores")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="robot-sim and the controller loop SCHED_FIFO at priority N during the run (1-99; needs "
                        "root; they then run before every normal process on their cores) [the normal policy]")
    p.add_argument("--profile", metavar="DIR", default=None,
                   help="write CPU-time profiles (cProfile) of the controller loop and robot-sim to DIR "
                        "(slows both: time figures of such a run are not representative)")


def run(args: argparse.Namespace) -> int:
    import os

    from ..experiments.realtime import RealtimeConfig, run_realtime
    from ._common import finish_experiment, resolve_run

    true_params, model, desc = resolve_run(args)
    duration = args.duration if args.duration is not None else (60.0 if args.full else 20.0)
    rates = [*(args.rate or []), *(args.rate_hz or [])] or [300.0]
    if args.profile:
        os.makedirs(args.profile, exist_ok=True)
    runs = []
    for name in args.controller or DEFAULT:
        for rate in rates:
            config = RealtimeConfig(controller=name, rate_hz=rate, duration_s=duration, segment_s=args.segment,
                                    phase_s=1e-3 * args.phase_ms, oracle=args.oracle, simulated=not args.no_sim,
                                    seed=args.seed, mocap_fit=args.mocap_fit, early_fusion=not args.no_early_fusion,
                                    pin=not args.no_pin, rt_priority=args.rt_priority)
            runs.append(run_realtime(config, true_params, model, args.params, args.robot, args.profile))
    return finish_experiment(args, {"runs": runs}, desc, realtime_table)


def realtime_table(payload: dict) -> str:
    """Per run: the timing table and the control figures, wall clock beside simulated time."""
    from ..experiments.report import markdown_table

    out = []
    for r in payload["runs"]:
        c, t, a = r["config"], r["timing"], r["accounting"]
        load = " → ".join(" ".join(f"{x:.2f}" for x in r[k]) for k in ("load_before", "load_after"))
        est = "oracle" if c["oracle"] else (f"real estimator, {c.get('mocap_fit', 'lm')} mocap fit, "
                                            f"{'early fusion' if c.get('early_fusion') else 'fused at the tick'}")
        cores = r.get("cores")
        pin = f"robot on core {cores[0]}, controller on core {cores[1]}" if cores else "not pinned"
        if c.get("rt_priority") is not None:
            pin += f", SCHED_FIFO {c['rt_priority']}"
        head = (f"### {c['controller']} at {c['rate_hz']:g} Hz, {c['duration_s']:g} s on the wall clock "
                f"({est}; {pin}); load average {load}")
        cpu = t.get("cpu", {})
        stats = [("wake-up lateness", t["wakeup_lateness"]), ("end-to-end latency", t["latency"]),
                 ("latency: reading → command sent", t.get("latency_to_send", t["latency"])),
                 ("latency: reading → plant step applying it", t.get("latency_to_plant_step", t["latency"])),
                 ("tick work", t["tick_work"]), ("feedback (step)", t["feedback"]),
                 ("preparation (after send)", t["preparation"])]
        stats += [(f"CPU: {label}", cpu[key]) for key, label in (
            ("tick", "tick (poll → next poll)"), ("to_command", "poll → command"),
            ("send_prepare", "send + preparation"), ("logging", "logging"), ("waiting", "waiting"),
            ("early_fusion", "early fusion (in waiting)")) if key in cpu]
        rows = [[name, s["median_ms"], s["p99_ms"], s["max_ms"], s["mean_ms"], s["steps"]] for name, s in stats]
        timing = markdown_table(["[ms]", "median", "p99", "max", "mean", "n"], rows)
        rb = r["robot"]
        counts = (f"deadline misses {t['deadline_misses']} of {t['ticks']} ticks ({t['deadline_miss_pct']:.3f} %); "
                  f"late readings {t['late_readings']}, stale {t['stale_readings']}, shed {t['shed_readings']}; "
                  f"messages {a['received']} received, {a['dropped']} dropped; commands {a['commands_sent']} "
                  f"sent, {a['acked']} applied, {a['refused']} refused, {a['unanswered']} unanswered; "
                  f"robot: {rb['late_steps']} late plant steps (max lag {1e3 * rb['max_lag_s']:.2f} ms), "
                  f"its state after the run {rb['state']}")
        if cpu:
            counts += (f"\n\nCPU: controller process {cpu['process_per_tick_ms']:.3f} ms per tick "
                       f"({100 * cpu.get('process_core_share', float('nan')):.1f} % of a core over the run), robot-sim "
                       f"{100 * cpu.get('robot_core_share', float('nan')):.1f} % of a core")
        if r.get("aborted"):
            counts += f"\n\n**aborted**: {r['aborted']}"
        w, s, d = r["wall_clock"] or {}, r["simulated"] or {}, r["relative_difference"] or {}
        keys = ("rms_error_deg", "final_error_deg", "settling_time_s", "unsettled_steps", "fallback_steps")
        figs = markdown_table(["control figure", "wall clock", "simulated time", "difference"],
                              [[k, w.get(k), s.get(k), _pct(d.get(k))]
                               for k in keys])
        out.append("\n\n".join([head, timing, counts, figs]))
    return "\n\n".join(out + _rates_summary(payload["runs"]))


def _rates_summary(runs: list[dict]) -> list[str]:
    """The highest rate each controller held (experiments.realtime.highest_rates), when several were run."""
    from ..experiments.realtime import highest_rates
    from ..experiments.report import markdown_table

    rates = {}
    for r in runs:
        rates.setdefault(r["config"]["controller"], []).append(r["config"]["rate_hz"])
    if all(len(v) < 2 for v in rates.values()):
        return []
    held = highest_rates(runs)
    rows = [[name, " ".join(f"{x:g}" for x in sorted(rates[name])),
             "none" if held[name] is None else f"{held[name]:g} Hz"] for name in rates]
    return ["### Highest rate held (<= 0.1 % deadline misses, not aborted, every lower rate held too)",
            markdown_table(["controller", "rates run [Hz]", "highest held"], rows)]


def _pct(x) -> str:
    import math

    return f"{100 * x:+.1f} %" if isinstance(x, float) and math.isfinite(x) else "–"
