"""Compile CasADi functions to C shared libraries, cached on disk by a hash of their code.

A function is generated as C (``casadi.CodeGenerator``), compiled with the system C compiler into
``<cache_dir>/<name>_<hash>.so`` and loaded with ``casadi.external``. The hash covers the generated
source, the compiler flags, the compiler's version and casadi's version, so a second construction with
the same model and options loads the cached library instead of compiling again. Nothing is compiled at
import time. Without a C compiler the function is returned as is (CasADi's interpreter) with a warning.

Security: loading a shared library runs its code, so the cache is never the working directory. It is
$NMPC_ARM_CACHE, else $XDG_CACHE_HOME/nmpc_arm, else ~/.cache/nmpc_arm, created private (0700); a
directory owned by another user or writable by group/others is refused (the library is then built in a
fresh private temporary directory). Next to each library, ``<lib>.sha256`` records the SHA-256 of the
bytes the compiler wrote; a library is loaded only when its content matches that record, otherwise it is
rebuilt (a planted, truncated or corrupted file is never run).
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import stat
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from .errors import ParameterError

CACHE_ENV = "NMPC_ARM_CACHE"
CACHE_SUBDIR = "nmpc_arm"
OPT_LEVELS = ("-O0", "-O1", "-O2", "-O3", "-Os")
# x86-64-v3 (AVX2, BMI2, FMA: Haswell / Zen and later) with contraction off, so a*b + c stays two
# roundings: the library computes the same bits as the baseline build, with shorter VEX code.
ISA_V3_FLAGS = ("-march=x86-64-v3", "-ffp-contract=off")
_V3_CPU_FLAGS = frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})


def host_isa_flags() -> tuple[str, ...]:
    """ISA_V3_FLAGS when this machine runs x86-64-v3 code (Linux /proc/cpuinfo), else () (baseline)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return ISA_V3_FLAGS if _V3_CPU_FLAGS <= set(line.split(":", 1)[1].split()) else ()
    except OSError:
        pass
    return ()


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
    """The cache directory: path, else $NMPC_ARM_CACHE, else $XDG_CACHE_HOME/nmpc_arm, else
    ~/.cache/nmpc_arm (not created here; see private_dir)."""
    if path is not None:
        return Path(path)
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / CACHE_SUBDIR


def unsafe_reason(folder: Path) -> str | None:
    """Why folder must not hold libraries we load (owned by another user, writable by group or
    others, not a directory), or None when it is private to this user."""
    try:
        st = folder.stat()
    except OSError as exc:
        return f"cannot stat: {exc}"
    if not stat.S_ISDIR(st.st_mode):
        return "not a directory"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"owned by uid {st.st_uid}, not {os.getuid()}"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def private_dir(path: str | os.PathLike | None = None) -> Path:
    """cache_dir(path), created with mode 0700 if missing; a fresh private temporary directory (with a
    warning) when that folder is unsafe (unsafe_reason)."""
    folder = cache_dir(path)
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        reason: str | None = f"cannot create: {exc}"
    else:
        reason = unsafe_reason(folder)
    if reason is None:
        return folder
    tmp = Path(tempfile.mkdtemp(prefix="nmpc_arm_cache_"))
    warnings.warn(f"compiled-code cache {folder} is unsafe ({reason}); building in {tmp} instead",
                  RuntimeWarning, stacklevel=3)
    return tmp


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _verified(lib: Path) -> bool:
    """lib exists and its bytes match the SHA-256 recorded when it was compiled."""
    record = lib.with_name(lib.name + ".sha256")
    try:
        return lib.is_file() and record.read_text().strip() == _digest(lib)
    except OSError:
        return False


def find_compiler() -> str | None:
    """The C compiler to use ($CC, else gcc, else cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


@functools.lru_cache(maxsize=8)
def _accepts(cc: str, flags: tuple[str, ...]) -> bool:
    """Whether the compiler cc accepts flags (compiles an empty unit with them; once per process)."""
    with tempfile.TemporaryDirectory() as tmp:
        c_file = Path(tmp) / "probe.c"
        c_file.write_text("int probe(void) { return 0; }\n")
        try:
            proc = subprocess.run([cc, *flags, "-c", str(c_file), "-o", str(Path(tmp) / "probe.o")],
                                  capture_output=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            return False
        return proc.returncode == 0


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
    host_isa: bool = False,
) -> CompileResult:
    """Return fun compiled to C (cached), or fun itself when enabled=False or no compiler exists.

    opt_level: one of OPT_LEVELS (-O1 keeps gcc time short on large generated functions).
    host_isa: add host_isa_flags() (the same results bit for bit, ≈ 20 % faster on large straight-line
    functions; a compiler that rejects them gets the baseline flags). The flags are part of the cache
    key, so a machine without the instruction set never loads such a library.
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
    isa = list(host_isa_flags()) if host_isa else []
    if isa and not _accepts(cc, tuple(isa)):
        isa = []
    flags = [opt_level, *isa, "-shared", "-fPIC", "-fno-math-errno"]
    key = hashlib.sha256("\n".join([src, " ".join(flags), _compiler_version(cc), ca.__version__]).encode())
    folder = private_dir(cache)
    lib = folder / f"{fun.name()}_{key.hexdigest()[:20]}.so"
    if _verified(lib):
        return CompileResult(ca.external(fun.name(), str(lib)), False, True, lib, 0.0)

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
        tmp_record = Path(tmp) / (lib.name + ".sha256")
        tmp_record.write_text(_digest(tmp_lib) + "\n")
        os.replace(tmp_lib, lib)  # library first: a reader that sees the new record sees this library
        os.replace(tmp_record, lib.with_name(lib.name + ".sha256"))
    elapsed = time.perf_counter() - t0
    return CompileResult(ca.external(fun.name(), str(lib)), True, False, lib, elapsed)
