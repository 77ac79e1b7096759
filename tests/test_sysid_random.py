"""Identification beyond the presets: plants drawn at random, 20–50 % off the preset in every joint parameter
(ideal profile), identified from the *preset* as the nominal model (only its geometry and link bodies are
known; its joint values are never used as estimates). The assertion is the drawn ground truth, every
parameter within 3 %.

- the open-loop plant with the sysid noise model (0.2° on the angles, 0.5 kPa on the pressures; `plant`
  mode): in the suite, NMPC_ARM_SYSID_PLANTS draws (default 1);
- the issue's target, the runner with the default sensors (the grub's joint fitted on its raw
  accelerometer readings, sysid/accel.py): in the suite, NMPC_ARM_SYSID_RUNNER_PLANTS draws of 40 s
  (default 1; `make sysid-fuzz` runs 4);
- the arm through the runner: NMPC_ARM_SYSID_ARM_PLANTS draws (default 0).
Draws are seeded (numpy SeedSequence of the test's constant and the draw index), so a failure names a
reproducible plant."""

import os
from dataclasses import replace

import numpy as np
import pytest

from nmpc_arm.params import ArmParams, grub, king_louie_arm
from nmpc_arm.sysid import SensorNoise, excite_and_log, identify

TOLERANCE_PCT = 3.0
DEVIATION = (0.2, 0.5)  # each parameter times 1 ± U(0.2, 0.5), the sign drawn too
PLANT_SECONDS, RUNNER_SECONDS, ARM_SECONDS = 40.0, 40.0, 60.0
N_GRUB = int(os.environ.get("NMPC_ARM_SYSID_PLANTS", "1"))
N_RUNNER = int(os.environ.get("NMPC_ARM_SYSID_RUNNER_PLANTS", "1"))
N_ARM = int(os.environ.get("NMPC_ARM_SYSID_ARM_PLANTS", "0"))
FREE_ACTUATED = ("gamma0_nm_per_kpa", "gamma1_nm_per_kpa", "k_stiff_nm_per_rad", "k_stiff_quad_nm_per_rad3",
                 "kd_nms_per_rad", "alpha_per_s")
FREE_PASSIVE = ("k_stiff_nm_per_rad", "kd_nms_per_rad")


def random_plant(preset: ArmParams, draw: int) -> ArmParams:
    """preset with every identifiable joint parameter multiplied by 1 ± U(DEVIATION) (draw: the seed).
    beta = alpha: the ideal profile's pressure loop has unit DC gain, it cannot represent beta != alpha."""
    rng = np.random.default_rng(np.random.SeedSequence([12, draw]))
    joints = []
    for j in preset.joints:
        names = FREE_ACTUATED if j.actuated else FREE_PASSIVE
        values = {n: getattr(j, n) * (1.0 + rng.choice((-1.0, 1.0)) * rng.uniform(*DEVIATION)) for n in names}
        if j.actuated:
            values["beta_per_s"] = values["alpha_per_s"]
        joints.append(replace(j, **values))
    return preset.with_joints(joints, name=f"{preset.name}_random{draw}")


def test_random_plant_is_20_to_50pct_off_in_every_parameter():
    preset = king_louie_arm()
    plant = random_plant(preset, 3)
    assert plant == random_plant(preset, 3) and plant != random_plant(preset, 4)
    for j0, j1 in zip(preset.joints, plant.joints, strict=True):
        for name in FREE_ACTUATED if j0.actuated else FREE_PASSIVE:
            dev = abs(getattr(j1, name) / getattr(j0, name) - 1.0)
            assert DEVIATION[0] <= dev <= DEVIATION[1], (j0.name, name, dev)
        assert j1.beta_per_s == j1.alpha_per_s and j1.p_max_kpa == j0.p_max_kpa


def _check_recovered(preset: ArmParams, truth: ArmParams, seconds: float, seed: int, **plant) -> None:
    result = identify(preset, excite_and_log(truth, seconds, seed=seed, **plant))
    rows = [r for r in result.table(truth) if r["rel_error_pct"] is not None]
    assert len(rows) >= 9 * truth.n_actuated
    bad = [(r["joint"], r["parameter"], round(r["rel_error_pct"], 2)) for r in rows
           if not abs(r["rel_error_pct"]) < TOLERANCE_PCT]
    assert not bad, f"{truth.name}, seed {seed}: {bad}"


@pytest.mark.slow
@pytest.mark.parametrize("draw", range(N_GRUB))
def test_grub_random_plant_recovered_within_3pct(draw):
    """A grub 20–50 % off the preset, 40 s open loop on the plant (PID + valve pressure loop) with the sysid
    noise model: every one of the 9 estimates (γ0, γ1, k0, k2, kd; α, β of each bladder) within 3 %
    (measured on draw 0: worst +2.42 %, the common scale)."""
    _check_recovered(grub(), random_plant(grub(), draw), PLANT_SECONDS, seed=draw, plant="plant",
                     noise=SensorNoise())


@pytest.mark.slow
@pytest.mark.parametrize("draw", range(N_RUNNER))
def test_grub_random_plant_through_runner_within_3pct(draw):
    """The issue's target: 40 s through the runner with the default sensors (accelerometers 0.05 m/s²,
    pressures 0.3 kPa): every estimate within 3 % (measured on draw 0: worst +1.62 %, k2; draws 0–3 with
    seeds 0–3: ≤ 1.79 %; the angle fit before the accelerometer output error: up to +7.3 %)."""
    _check_recovered(grub(), random_plant(grub(), draw), RUNNER_SECONDS, seed=draw, plant="runner")


@pytest.mark.slow
@pytest.mark.parametrize("draw", range(N_ARM))
def test_arm_random_plant_recovered_within_3pct(draw):
    """The arm 20–50 % off the preset (the passive shoulder's k0, kd too), 60 s through the runner with the
    default sensors (mocap, pressures): every estimate within 3 % (the passive joint's k2 is held at 0)."""
    _check_recovered(king_louie_arm(), random_plant(king_louie_arm(), draw), ARM_SECONDS, seed=draw, plant="runner")
