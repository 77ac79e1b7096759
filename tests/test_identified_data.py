"""The identified parameter files the experiments' controllers load (nmpc_arm/data/*_identified.toml,
written by `make identify` = `nmpc-arm sysid` on the default-noise plant) are valid and close to the
plant's truth within the sysid tolerance documented in docs/sysid.md (3 % under default noise)."""

import dataclasses
from importlib import resources

import pytest

from nmpc_arm.params import load_params, preset

TOLERANCE = 0.03  # docs/sysid.md: worst case over seeds ~2 % under default noise, bound 1.5x that


@pytest.mark.parametrize("name", ["grub", "king_louie_arm"])
def test_identified_file_is_close_to_truth(name):
    path = resources.files("nmpc_arm") / "data" / f"{name}_identified.toml"
    ident, truth = load_params(path), preset(name)
    assert ident.dh == truth.dh and ident.links == truth.links
    assert ident.joint_names == truth.joint_names
    for ji, jt in zip(ident.joints, truth.joints, strict=True):
        for f in dataclasses.fields(jt):
            vt, vi = getattr(jt, f.name), getattr(ji, f.name)
            if isinstance(vt, float) and vt != 0.0:
                assert abs(vi - vt) <= TOLERANCE * abs(vt), (jt.name, f.name, vi, vt)
            else:
                assert vi == vt, (jt.name, f.name, vi, vt)
