"""Compile C sources into a content-addressed, per-user build cache.

A build is keyed by the SHA-256 of (source text, compiler command, compiler version, host CPU flags): the
flags include ``-march=native``, so a cache dir shared between different CPUs must not mix their builds.
The cache dir is ``$MMPPI_CACHE_DIR`` or ``~/.cache/mmppi``.

Writes are atomic: the compiler writes a uniquely named temporary file in the cache dir, which is then
``os.replace``-d onto the final name. Two processes building the same kernel at once both succeed (each
renames its own complete file; the last rename wins and both files are identical).
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

#: gcc flags for generated kernels. -fno-math-errno and -fno-trapping-math (instead of -ffast-math, which
#: would assume no NaN/inf and break NaN propagation) let gcc vectorize libm calls and if-convert selects;
#: -fno-builtin-sin/cos stop gcc fusing sin(x) and cos(x) into sincos(), which has no usable vector form;
#: -mprefer-vector-width=512 uses the full AVX-512 width where there is one (about 20% faster on a
#: Sapphire Rapids core than gcc's default 256; a no-op on AVX2-only CPUs).
C_FLAGS = (
    "-O3",
    "-march=native",
    "-mprefer-vector-width=512",
    "-fopenmp",
    "-fPIC",
    "-shared",
    "-std=c11",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-fno-builtin-sin",
    "-fno-builtin-cos",
    "-fno-builtin-sinf",
    "-fno-builtin-cosf",
)
#: Link order: libmvec (vector math) before libm.
C_LIBS = ("-lmvec", "-lm")


class CompilerNotFoundError(RuntimeError):
    """No C compiler; the message suggests ``backend="casadi"``."""


class CompileError(RuntimeError):
    """The compiler rejected a generated source; the message holds its output and the source's path."""


def cache_dir() -> Path:
    """Per-user build cache directory (created if missing)."""
    path = Path(os.environ.get("MMPPI_CACHE_DIR") or Path.home() / ".cache" / "mmppi")
    path.mkdir(parents=True, exist_ok=True)
    return path


def find_cc() -> str:
    """Path of the C compiler (``$CC`` or gcc)."""
    cc = os.environ.get("CC", "gcc")
    path = shutil.which(cc)
    if path is None:
        raise CompilerNotFoundError(
            f"C compiler {cc!r} not found; install gcc (or set $CC), or use backend='casadi'"
        )
    return path


@functools.cache
def _compiler_version(cc: str) -> str:
    out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=False)
    return out.stdout.splitlines()[0] if out.stdout else cc


@functools.cache
def _cpu_flags() -> str:
    # -march=native depends on the CPU, not only on the compiler: fold its feature flags into the key.
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def source_hash(source: str, *extra: str) -> str:
    """Hex SHA-256 of ``source`` and ``extra`` strings."""
    h = hashlib.sha256(source.encode())
    for e in extra:
        h.update(b"\0" + e.encode())
    return h.hexdigest()


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a unique temporary file in the same directory and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; these are ordinary source files
    os.replace(tmp, path)


def build_shared_library(source: str, stem: str, flags: tuple[str, ...] = C_FLAGS) -> Path:
    """Compile C ``source`` into a shared library in the cache; return its path (cached when unchanged).

    Args:
        source: full C translation unit.
        stem: readable file-name prefix (the hash is appended).
        flags: compiler flags (part of the cache key).

    Raises:
        CompilerNotFoundError: no C compiler.
        CompileError: the compiler failed; the message includes its output and the source's path.
    """
    cc = find_cc()
    key = source_hash(source, cc, _compiler_version(cc), _cpu_flags(), *flags, *C_LIBS)[:20]
    root = cache_dir()
    lib = root / f"{stem}_{key}.so"
    if lib.exists():
        return lib
    src = root / f"{stem}_{key}.c"
    atomic_write(src, source)
    fd, tmp = tempfile.mkstemp(dir=root, prefix=lib.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        cmd = [cc, *flags, str(src), "-o", tmp, *C_LIBS]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise CompileError(
                f"compiling generated source {src} failed (exit {proc.returncode}):\n"
                f"$ {' '.join(cmd)}\n{proc.stderr.strip()}"
            )
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


def vectorization_report(source: str, flags: tuple[str, ...] = C_FLAGS) -> str:
    """gcc's ``-fopt-info-vec-optimized`` output for ``source`` (compiled to a throwaway object)."""
    cc = find_cc()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "kernel.c"
        src.write_text(source)
        flags = tuple(f for f in flags if f != "-shared")
        cmd = [cc, *flags, "-c", str(src), "-o", str(Path(tmp) / "kernel.o"), "-fopt-info-vec-optimized"]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise CompileError(f"compiling {src} failed:\n{proc.stderr.strip()}")
        return proc.stderr
