"""nmpc_arm/models.py picks the identified files of the true parameters' plant profile: nmpc_arm/data/ for
'ideal', nmpc_arm/data/hardware/ for 'hardware' (same names), and names the missing file and its make
target. The loaded parameters are checked against the file's own contents, read with tomllib."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

import nmpc_arm
from nmpc_arm.actuator.profile import with_profile
from nmpc_arm.errors import ParameterError
from nmpc_arm.models import (
    MODEL_FORMS,
    controller_models,
    estimator_model,
    identified_path,
    model_params,
)
from nmpc_arm.params import grub, king_louie_arm, load_params

DATA = Path(nmpc_arm.__file__).parent / "data"
SUFFIX = {"coupled": "identified", "decoupled": "identified_decoupled", "impedance": "identified_impedance"}
JOINT_KEYS = ("gamma0_nm_per_kpa", "gamma1_nm_per_kpa", "k_stiff_nm_per_rad", "k_stiff_quad_nm_per_rad3",
              "kd_nms_per_rad", "alpha_per_s", "beta_per_s")


def _assert_equals_file(params, path: Path) -> None:
    """Name, gravity and every actuated joint's dynamic parameters as written in the TOML file."""
    doc = tomllib.loads(path.read_text())
    assert params.name == doc["name"]
    assert params.gravity_m_s2 == tuple(doc["gravity_m_s2"])
    assert params.hardware is None and "hardware" not in doc  # a controllers' model has no hardware table
    for joint, row in zip(params.joints, doc["joints"], strict=True):
        assert joint.name == row["name"]
        for key in JOINT_KEYS:
            assert getattr(joint, key) == row[key], (path.name, joint.name, key)


@pytest.mark.parametrize("arm", [grub, king_louie_arm])
@pytest.mark.parametrize("profile, folder", [("ideal", DATA), ("hardware", DATA / "hardware")])
def test_identified_models_come_from_the_plant_profiles_folder(profile, folder, arm):
    true = with_profile(arm(), profile)
    models = controller_models("identified", true)
    assert set(models.by_form) == set(MODEL_FORMS)
    for form in MODEL_FORMS:
        path = folder / f"{arm().name}_{SUFFIX[form]}.toml"
        assert Path(models.paths[form]) == path == identified_path(arm().name, form, profile)
        _assert_equals_file(models.form(form), path)
    assert model_params("identified", true)[0] == models.estimator()
    # the estimator of a per-joint controller gets the coupled file of the same profile
    assert estimator_model(models.for_controller("four-state"), profile) == models.estimator()


@pytest.mark.parametrize("arm", [grub, king_louie_arm])
def test_hardware_and_ideal_files_differ(arm):
    """The hardware profile's controllers are not silently given the ideal plant's models."""
    ideal = controller_models("identified", arm())
    hard = controller_models("identified", with_profile(arm(), "hardware"))
    for form in MODEL_FORMS:
        for i in arm().actuated_indices:
            assert ideal.form(form).joints[i] != hard.form(form).joints[i]


def test_a_missing_file_is_named_with_its_make_target():
    nobody = with_profile(replace(grub(), name="no_such_arm"), "hardware")
    with pytest.raises(ParameterError, match=r"nmpc_arm/data/hardware/no_such_arm_identified\.toml.*"
                                             r"make identify-hardware"):
        controller_models("identified", nobody)
    with pytest.raises(ParameterError, match=r"nmpc_arm/data/no_such_arm_identified\.toml.*make identify"):
        model_params("identified", replace(grub(), name="no_such_arm"))
    with pytest.raises(ParameterError, match="profile"):
        identified_path("grub", "coupled", "real")


def test_a_hardware_form_without_a_hardware_fit_is_the_ideal_plants_fit_and_says_so(capsys, monkeypatch):
    """An arm with only its coupled form identified on the hardware plant (king_louie_arm with its
    per-joint hardware files hidden): the per-joint forms are the ideal-plant files, loaded as they are
    (value check against the file), and the substitution is named in the description and on stderr."""
    import nmpc_arm.models as models_module

    real = models_module.identified_path

    def coupled_only_on_hardware(arm_name, form="coupled", profile="ideal"):
        return None if profile == "hardware" and form != "coupled" else real(arm_name, form, profile)

    monkeypatch.setattr(models_module, "identified_path", coupled_only_on_hardware)
    hard = controller_models("identified", with_profile(king_louie_arm(), "hardware"))
    assert hard.paths["coupled"].endswith("hardware/king_louie_arm_identified.toml")
    decoupled = identified_path("king_louie_arm", "decoupled", "ideal")
    assert hard.paths["decoupled"] == str(decoupled)
    assert hard.form("decoupled") == load_params(decoupled)
    assert "king_louie_arm_identified_decoupled.toml (ideal-plant fit)" in hard.description
    assert "ideal-plant fit" in capsys.readouterr().err
