"""The compiled-code cache: private, outside the working directory, content-verified before loading."""

from __future__ import annotations

import shutil

import casadi as ca
import pytest

from nmpc_arm import codegen


def _fun(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("nmpc_arm_test_f", [x], [scale * ca.sumsqr(x)])


@pytest.fixture
def home(tmp_path, monkeypatch):
    """No $NMPC_ARM_CACHE; the user cache under tmp_path/xdg; the working directory tmp_path/work."""
    monkeypatch.delenv(codegen.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return tmp_path


pytestmark = pytest.mark.skipif(codegen.find_compiler() is None, reason="needs a C compiler")


def test_default_cache_is_the_private_user_cache_not_the_working_directory(home):
    res = codegen.compile_function(_fun(1.0))
    assert res.compiled_now and res.path.parent == home / "xdg" / "nmpc_arm"
    assert (res.path.parent.stat().st_mode & 0o777) == 0o700
    again = codegen.compile_function(_fun(1.0))
    assert again.cached and not again.compiled_now
    assert float(again.function([1.0, 2.0])) == pytest.approx(5.0, abs=0)


def test_a_library_planted_in_the_working_directory_is_never_loaded(home, tmp_path):
    # The planted library defines the same function name; it computes 1000·|x|² instead of |x|².
    evil = codegen.compile_function(_fun(1000.0), cache=tmp_path / "evil").path
    genuine_name = codegen.compile_function(_fun(1.0), cache=tmp_path / "probe").path.name
    planted = home / "work" / ".nmpc_arm_cache"
    planted.mkdir()
    shutil.copy(evil, planted / genuine_name)
    shutil.copy(evil.with_name(evil.name + ".sha256"), planted / (genuine_name + ".sha256"))
    res = codegen.compile_function(_fun(1.0))
    assert res.path.parent != planted
    assert float(res.function([1.0, 2.0])) == pytest.approx(5.0, abs=0)


def test_a_library_whose_bytes_do_not_match_the_record_is_rebuilt(home, tmp_path):
    first = codegen.compile_function(_fun(1.0))
    evil = codegen.compile_function(_fun(1000.0), cache=tmp_path / "evil").path
    swap = first.path.with_name("swap.tmp")
    shutil.copy(evil, swap)
    swap.replace(first.path)  # same name, other content (a new file: the loaded one stays mapped intact)
    res = codegen.compile_function(_fun(1.0))
    assert res.compiled_now and not res.cached
    assert float(res.function([1.0, 2.0])) == pytest.approx(5.0, abs=0)
    first.path.with_name(first.path.name + ".sha256").unlink()  # no record at all: rebuilt too
    assert codegen.compile_function(_fun(1.0)).compiled_now


def test_a_cache_writable_by_others_is_refused(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.warns(RuntimeWarning, match="unsafe"):
        res = codegen.compile_function(_fun(1.0), cache=shared)
    assert res.path.parent != shared and not any(shared.iterdir())
    assert float(res.function([1.0, 2.0])) == pytest.approx(5.0, abs=0)


def test_host_isa_build_computes_the_same_bits_as_the_baseline_build(tmp_path):
    """host_isa=True (x86-64-v3 where the machine has it, contraction off) changes the code, not the
    numbers: a multiply-add heavy function gives bit-identical results to the baseline build on random
    inputs (with a*b + c fused into one rounding they would differ in the last bits)."""
    import numpy as np

    x = ca.SX.sym("x", 8)
    y = x
    for k in range(6):
        y = y * ca.sin(y + 0.1 * k) + ca.sqrt(y * y + 1.0) * ca.fmax(y, 0.3) - ca.mtimes(ca.DM.ones(8, 8), y) / 7.0
    fun = ca.Function("isa_probe", [x], [y])
    base = codegen.compile_function(fun, cache=tmp_path / "a", opt_level="-O2")
    isa = codegen.compile_function(fun, cache=tmp_path / "b", opt_level="-O2", host_isa=True)
    assert base.path is not None and isa.path is not None
    if codegen.host_isa_flags():
        assert base.path.name != isa.path.name  # other flags: another library
    xs = np.random.default_rng(0).uniform(-2.0, 2.0, (400, 8))
    a = np.array([np.asarray(base.function(r)).ravel() for r in xs])
    b = np.array([np.asarray(isa.function(r)).ravel() for r in xs])
    ref = np.array([np.asarray(fun(r)).ravel() for r in xs])
    assert np.array_equal(a, ref) and np.array_equal(b, ref)
