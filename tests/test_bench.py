"""`nmpc-arm bench`: DESIGN keys, consistent statistics, one entry per requested controller."""

from __future__ import annotations

import json

import numpy as np

from nmpc_arm import cli
from nmpc_arm.experiments.bench import _RecordingController
from nmpc_arm.experiments.setup import make_controller, solve_time_stats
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
