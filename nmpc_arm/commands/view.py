"""`nmpc-arm view`: the arm in meshcat (localhost only): a logged run played at real speed, or saved as
a self-contained HTML animation; with no log, the arm at q = 0 (or --q-deg)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    from ..cli import add_common

    p = sub.add_parser("view", help="show the arm, or play a run log, in meshcat; or save it as HTML")
    add_common(p)
    p.add_argument("--log", metavar="RUN.npz", default=None,
                   help="run log (NPZ with t_s, q_true_rad, goal_rad) to play or save")
    p.add_argument("--html", metavar="OUT.html", default=None,
                   help="save a self-contained HTML page (an animation with --log) instead of serving")
    p.add_argument("--q-deg", metavar="DEG", type=float, nargs="+", default=None,
                   help="joint angles [deg] for the static view, one per joint (default 0)")
    p.add_argument("--goal-deg", metavar="DEG", type=float, nargs="+", default=None,
                   help="goal angles [deg] of the actuated joints for the static view's ghost")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor [%(default)s]")
    p.add_argument("--no-wait", action="store_true",
                   help="start playing at once instead of waiting for a browser to connect")
    p.set_defaults(func=run)


def _radians(name: str, values, n: int):
    from ..errors import ShapeError

    if values is None:
        return None
    if len(values) != n:
        raise ShapeError(name, (len(values),), (n,))
    return np.radians(np.asarray(values, dtype=float))


def run(args: argparse.Namespace) -> int:
    from .. import viz
    from ..params import resolve_params
    from ..results import write_results

    params = resolve_params(args.params)
    q = _radians("--q-deg", args.q_deg, params.n_joints)
    goal = _radians("--goal-deg", args.goal_deg, params.n_actuated)
    run_log = viz.load_run(args.log) if args.log else None
    summary: dict = {"log": args.log, "html": args.html}
    if run_log is not None:
        t, q_log, goal_log = run_log
        summary.update(samples=int(len(t)), duration_s=float(t[-1] - t[0]) if len(t) else 0.0)
    if args.html:
        if run_log is not None:
            viz.animate_html(params, t, q_log, goal_log, path=args.html)
        else:
            viz.pose_html(params, q, goal, path=args.html)
        print(f"wrote {args.html}")
    else:
        # SIGTERM as SystemExit, so that leaving the `with` block stops the server subprocess
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        with viz.LocalViewer() as viewer:
            summary["web_url"] = viewer.web_url
            print(f"open {viewer.web_url} (served on 127.0.0.1 only)")
            if run_log is not None:
                if not args.no_wait:
                    print("waiting for a browser to connect ...")
                    viewer.vis.wait()
                viz.play(viewer.vis, params, t, q_log, goal_log, speed=args.speed)
                print(f"played {len(t)} samples ({summary['duration_s']:.3g} s); Ctrl-C to quit")
            else:
                viz.show_pose(viewer.vis, params, q, goal)
                print("Ctrl-C to quit")
            write_results(args.json, summary, args.params, args.seed)
            try:
                threading.Event().wait()  # keep serving until Ctrl-C
            except KeyboardInterrupt:
                pass
        return 0
    write_results(args.json, summary, args.params, args.seed)
    return 0
