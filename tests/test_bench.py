"""`nmpc-arm bench`: DESIGN keys, consistent statistics, one entry per requested controller."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from nmpc_arm import cli
from nmpc_arm.control.registry import make_controller
from nmpc_arm.experiments.bench import _RecordingController
from nmpc_arm.experiments.setup import solve_time_stats
from nmpc_arm.params import king_louie_arm
from nmpc_arm.signals import StateEstimate


def test_solve_time_stats_match_numpy():
    s = np.array([1e-3, 2e-3, 3e-3, 10e-3])
    st = solve_time_stats(s)
    assert st["mean_ms"] == np.float64(4.0) and st["median_ms"] == 2.5 and st["max_ms"] == 10.0
    assert abs(st["p99_ms"] - np.percentile(1e3 * s, 99)) < 1e-12 and st["steps"] == 4


def test_bench_cli_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    rc = cli.main(["bench", "--controller", "four-state", "--controller", "two-state", "--duration", "0.2",
                   "--json", str(path)])
    assert rc == 0
    doc = json.loads(path.read_text())
    assert set(doc["controllers"]) == {"four-state", "two-state"}
    for s in doc["controllers"].values():
        assert {"mean_ms", "median_ms", "p99_ms", "max_ms", "steps"} <= s.keys()
        assert s["steps"] == 60  # 0.2 s at 300 Hz
        assert 0.0 < s["median_ms"] <= s["p99_ms"] <= s["max_ms"] and s["mean_ms"] <= s["max_ms"]
        # the step's thread CPU time lies inside the runner's wall-clock window of the same step, step by
        # step, so every order statistic is at most the wall clock's
        c = s["cpu_ms"]
        assert c["steps"] == 60 and 0.0 < c["median_ms"] <= c["p99_ms"] <= c["max_ms"]
        assert c["median_ms"] <= s["median_ms"] and c["p99_ms"] <= s["p99_ms"] and c["max_ms"] <= s["max_ms"]
    assert doc["plant_realtime_factor"] > 0.0
    assert {"params", "seed", "versions"} <= doc.keys()
    assert "four-state" in capsys.readouterr().out


def test_recording_controller_keeps_numeric_info_timings():
    p = king_louie_arm()
    rec = _RecordingController(make_controller("four-state", p))
    est = StateEstimate(0.0, np.zeros(p.n_joints), np.zeros(p.n_joints), np.zeros(2 * p.n_actuated))
    rec.reset(est)
    out = rec.step(0.0, est, np.full(p.n_actuated, 0.2))
    expected = {k for k, v in out.info.items() if k.endswith("_s") and isinstance(v, (int, float, np.floating))}
    assert set(rec.timings) == expected
    assert all(len(v) == 1 for v in rec.timings.values())


def test_bench_rti_interleaves_independent_variants(tmp_path):
    """Two copies of the same controller (a named variant and the same class by MODULE:CLASS) interleaved:
    each has its own plant, so their trajectories are identical (final error to 1e-12 deg) whatever the
    order they step in; the figures count steps − warmup samples; stdout has only the table (the solver's
    banner goes to stderr)."""
    path = tmp_path / "rti.json"
    run = subprocess.run([sys.executable, "-m", "nmpc_arm.cli", "bench-rti", "--steps", "12", "--warmup", "2",
                          "--variants", "blocked", "copy=nmpc_arm.control.rti:RealtimeNmpc", "--json", str(path)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    # the qpOASES banner is silenced at its source (quiet.py): on neither stream
    assert run.stdout.startswith("| variant |") and "qpOASES" not in run.stdout
    doc = json.loads(path.read_text())
    a, b = doc["variants"]["blocked"], doc["variants"]["copy=nmpc_arm.control.rti:RealtimeNmpc"]
    assert a["step"]["steps"] == b["latency"]["steps"] == 10
    assert abs(a["final_error_deg"] - b["final_error_deg"]) < 1e-12 and a["fallbacks"] == b["fallbacks"] == 0
    assert 0.0 < a["step"]["median_ms"] <= a["step"]["max_ms"] and a["nz"] == b["nz"]
