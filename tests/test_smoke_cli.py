"""The command line lists its subcommands and runs `info` on both presets."""

import json

import pytest

from nmpc_arm.cli import main


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "info" in capsys.readouterr().out


@pytest.mark.parametrize("preset", ["grub", "king_louie_arm"])
def test_info_writes_results(tmp_path, preset):
    path = tmp_path / "info.json"
    assert main(["info", "--params", preset, "--json", str(path)]) == 0
    doc = json.loads(path.read_text())
    assert doc["params"] == preset and set(doc["versions"]) == {"nmpc_arm", "casadi", "pinocchio"}
