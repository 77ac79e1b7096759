"""The command line on bad input and interrupts: one line on stderr, exit code 2 or 130, no traceback,
output paths refused before any computation."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from nmpc_arm.cli import EXIT_BAD_INPUT, EXIT_INTERRUPTED, main


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("argv, match", [
    (["multi-step", "--json", ""], "--json '': an empty path"),
    (["multi-step", "--out", ""], "--out '': an empty path"),
])
def test_empty_output_paths_are_refused(capsys, argv, match):
    assert main(argv) == EXIT_BAD_INPUT
    assert match in _one_error_line(capsys)


def test_unwritable_output_paths_are_refused_before_the_run(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert main(["multi-step", "--json", str(blocker / "r.json")]) == EXIT_BAD_INPUT
    assert "is not a directory" in _one_error_line(capsys)
    assert main(["multi-step", "--out", str(blocker)]) == EXIT_BAD_INPUT
    assert "an existing file, not a directory" in _one_error_line(capsys)
    assert main(["multi-step", "--json", str(tmp_path)]) == EXIT_BAD_INPUT
    assert "a directory, not a file" in _one_error_line(capsys)


@pytest.mark.parametrize("argv", [["info", "--seed", "-1"], ["info", "--seed", "x"], ["no-such-command"]])
def test_bad_arguments_give_one_line_and_code_2(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == EXIT_BAD_INPUT
    _one_error_line(capsys)


def test_a_bad_parameter_file_gives_one_line_and_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"\xff\xfe not text")
    assert main(["info", "--params", str(bad)]) == EXIT_BAD_INPUT
    assert "not UTF-8" in _one_error_line(capsys)


def test_sigint_exits_130_with_one_line(tmp_path):
    # (Ctrl-C inside an Ipopt solve: tests/test_nmpc.py::test_ctrl_c_during_an_ipopt_solve_stops_the_run)
    cmd = [sys.executable, "-m", "nmpc_arm.cli", "step-series", "--params", "grub", "--plant", "ideal", "--full",
           "--oracle", "--controller", "two-state", "--controller", "four-state", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        first = proc.stderr.readline()  # the progress bar's first line: the trials are running
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    err = first + err
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "trials to run" in first, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err and lines[-1].startswith("nmpc-arm step-series: interrupted"), err


@pytest.mark.parametrize("command", ["multi-step", "repeatability", "pick-place", "compare", "robustness"])
def test_an_arm_experiment_on_the_grub_is_refused_in_one_line(capsys, command):
    assert main([command, "--params", "grub", "--oracle"]) == EXIT_BAD_INPUT
    assert "an arm with 5 actuated joints" in _one_error_line(capsys)


@pytest.mark.parametrize("argv", [["pick-place", "--trials", "0"], ["repeatability", "--trials=-3"]])
def test_zero_or_negative_trial_counts_are_refused(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == EXIT_BAD_INPUT
    assert "must be >= 1" in _one_error_line(capsys)


@pytest.mark.parametrize("argv, match", [(["info", "--json", "a\x00b"], "NUL"), (["info", "--params", "a\x00b"],
                                                                                   "not a valid path")])
def test_paths_with_a_nul_byte_are_refused_in_one_line(capsys, argv, match):
    assert main(argv) == EXIT_BAD_INPUT
    assert match in _one_error_line(capsys)
