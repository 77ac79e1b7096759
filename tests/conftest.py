"""Shared fixtures, built once per test session: the presets (``arm``: King Louie's arm, ``grub``), the arm
with its committed identified model (``arm_models``), a private compiled-code cache (``cache``), and
``chromium``: a headless Chromium binary for tests marked ``browser``. Parameter sets are frozen, so one
instance serves every test."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture(scope="session")
def arm():
    """King Louie's right arm (the preset; frozen)."""
    from nmpc_arm.params import king_louie_arm

    return king_louie_arm()


@pytest.fixture(scope="session")
def grub_arm():
    """The one-joint grub (the preset; frozen)."""
    from nmpc_arm.params import grub

    return grub()


@pytest.fixture(scope="session")
def arm_models(arm):
    """(true arm, the controllers' identified models of it: nmpc_arm/data/, each controller's own form,
    models.ControllerModels)."""
    from nmpc_arm.models import controller_models

    return arm, controller_models("identified", arm)


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    """A private compiled-code cache directory for the session, shared by the session's pytest-xdist
    workers (libraries are written atomically, codegen.compile_library), so each compiles once."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return str(tmp_path_factory.mktemp("nmpc_arm_cache"))
    shared = tmp_path_factory.getbasetemp().parent / "nmpc_arm_cache"
    shared.mkdir(mode=0o700, exist_ok=True)
    return str(shared)


@pytest.fixture(scope="session")
def chromium() -> Path:
    """Path of /usr/bin/chromium; installs the Debian package (as root) where it is missing, else skips."""
    if not CHROMIUM.exists():
        if os.geteuid() != 0 or shutil.which("apt-get") is None:
            pytest.skip("chromium is not installed and this is not root with apt-get to install it")
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        cmd = ["apt-get", "install", "-y", "--no-install-recommends", "chromium"]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
        if done.returncode != 0:  # a fresh machine has no package lists yet
            subprocess.run(["apt-get", "update"], env=env, capture_output=True, text=True, timeout=900)
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
        if done.returncode != 0 or not CHROMIUM.exists():
            pytest.skip(f"apt-get install chromium failed ({done.returncode}): {done.stderr[-500:]}")
    return CHROMIUM
