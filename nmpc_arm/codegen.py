"""Compile CasADi functions to C shared libraries, cached on disk by a hash of their code.

A function is generated as C (``casadi.CodeGenerator``), compiled with the system C compiler into
``<cache_dir>/<name>_<hash>.so`` and loaded with ``casadi.external``. The hash covers the generated
source, the compiler flags, the compiler's version and casadi's version, so a second construction with
the same model and options loads the cached library instead of compiling again. Nothing is compiled at
import time. Without a C compiler the function is returned as is (CasADi's interpreter) with a warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .errors import ParameterError

CACHE_ENV = "NMPC_ARM_CACHE"
DEFAULT_CACHE_DIR = ".nmpc_arm_cache"
OPT_LEVELS = ("-O0", "-O1", "-O2", "-O3", "-Os")


@dataclass(frozen=True)
class CompileResult:
    """function: the callable (compiled external, or the original when interpreted);
    compiled_now: True when this call ran the compiler; cached: True when an existing .so was loaded;
    path: the shared library (None when interpreted); compile_time_s [s] (0 unless compiled_now)."""

    function: ca.Function
    compiled_now: bool
    cached: bool
    path: Path | None
    compile_time_s: float


def cache_dir(path: str | os.PathLike | None = None) -> Path:
    """The cache directory: path, else $NMPC_ARM_CACHE, else ./.nmpc_arm_cache."""
    return Path(path if path is not None else os.environ.get(CACHE_ENV, DEFAULT_CACHE_DIR))


def find_compiler() -> str | None:
    """The C compiler to use ($CC, else gcc, else cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def _compiler_version(cc: str) -> str:
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=10).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def _source(fun: ca.Function) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False})
        cg.add(fun)
        src = Path(tmp) / f"{fun.name()}.c"
        cg.generate(str(Path(tmp)) + os.sep)
        return src.read_text()


def compile_function(
    fun: ca.Function, *, cache: str | os.PathLike | None = None, opt_level: str = "-O1", enabled: bool = True,
) -> CompileResult:
    """Return fun compiled to C (cached), or fun itself when enabled=False or no compiler exists.

    opt_level: one of OPT_LEVELS (-O1 keeps gcc time short on large generated functions).
    The library is written atomically (compiled to a temporary name, then renamed), so parallel
    processes sharing a cache never load a half-written file.
    """
    if opt_level not in OPT_LEVELS:
        raise ParameterError("opt_level", opt_level, f"one of {OPT_LEVELS}", "compile_function")
    if not enabled:
        return CompileResult(fun, False, False, None, 0.0)
    cc = find_compiler()
    if cc is None:
        warnings.warn(f"no C compiler found: '{fun.name()}' runs in CasADi's interpreter (slower)",
                      RuntimeWarning, stacklevel=2)
        return CompileResult(fun, False, False, None, 0.0)
    src = _source(fun)
    flags = [opt_level, "-shared", "-fPIC", "-fno-math-errno"]
    key = hashlib.sha256("\n".join([src, " ".join(flags), _compiler_version(cc), ca.__version__]).encode())
    folder = cache_dir(cache)
    lib = folder / f"{fun.name()}_{key.hexdigest()[:20]}.so"
    if lib.exists():
        return CompileResult(ca.external(fun.name(), str(lib)), False, True, lib, 0.0)
    folder.mkdir(parents=True, exist_ok=True)
    import time

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        c_file = Path(tmp) / f"{fun.name()}.c"
        c_file.write_text(src)
        tmp_lib = Path(tmp) / lib.name
        proc = subprocess.run([cc, *flags, str(c_file), "-o", str(tmp_lib), "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            warnings.warn(f"compiling '{fun.name()}' failed ({proc.stderr.strip()[:300]}); using the interpreter",
                          RuntimeWarning, stacklevel=2)
            return CompileResult(fun, False, False, None, 0.0)
        os.replace(tmp_lib, lib)
    elapsed = time.perf_counter() - t0
    return CompileResult(ca.external(fun.name(), str(lib)), True, False, lib, elapsed)
