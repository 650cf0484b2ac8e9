"""Compile C sources into a content-addressed, per-user build cache.

A build is keyed by the SHA-256 of (source text, compiler command, compiler version, host CPU flags): the
flags include ``-march=native``, so a cache dir shared between different CPUs must not mix their builds.
The cache dir is ``$MMPPI_CACHE_DIR`` or ``~/.cache/mmppi``. If that dir cannot be created or written, one
warning names it and the process uses a private temporary dir (``tempfile.mkdtemp``, ``mmppi-cache-*``,
removed at exit) instead for the rest of its builds.

An entry ``<stem>_<key>.so`` comes with its source ``<stem>_<key>.c`` and a manifest ``<stem>_<key>.json``
(``key``, ``size`` and ``sha256`` of the ``.so`` bytes, the compiler ``command``), written after the
``.so`` is in place. A cached ``.so`` is used only if its manifest exists, parses and matches the file's
size and SHA-256; otherwise (a truncated or partly written file, an entry from a version without
manifests) it is rebuilt, never loaded, with a warning. A successful check is remembered per process,
keyed by the stat (inode, mtime, size) of both files, so repeated builds of a cached kernel stay cheap.

Writes are atomic: the compiler writes a uniquely named temporary file in the cache dir, which is then
``os.replace``-d onto the final name; the manifest is replaced the same way. A build holds an advisory lock
on ``<stem>_<key>.lock`` (``flock``), so a second process building the same kernel waits, then finds the
first one's verified entry and uses it; both succeed. Where locking is unavailable, both build and the
last rename wins (the files are identical).
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # not on Windows: builds there run unlocked (still atomic)
    fcntl = None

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


#: Configured cache dirs found unwritable in this process -> the private temporary dir used instead.
_fallback_dirs: dict[Path, Path] = {}
_fallback_lock = threading.Lock()


def cache_dir() -> Path:
    """Build cache directory: the configured one (created if missing), or this process's fallback for it.

    The configured dir is ``$MMPPI_CACHE_DIR`` or ``~/.cache/mmppi``. If it cannot be created or written,
    a private ``mmppi-cache-*`` temporary dir is made, announced with one warning, and returned from then on.
    """
    path = Path(os.environ.get("MMPPI_CACHE_DIR") or Path.home() / ".cache" / "mmppi")
    with _fallback_lock:
        if path in _fallback_dirs:
            return _fallback_dirs[path]
        try:
            _check_writable(path)
        except OSError as err:
            _fallback_dirs[path] = _make_fallback_dir(path, err)
            return _fallback_dirs[path]
    return path


def _check_writable(path: Path) -> None:
    """Create ``path`` if missing and create and delete a probe file in it; raise ``OSError`` on failure."""
    # A real write, not os.access: access() checks the real (not effective) uid and can be wrong on
    # network file systems that map or squash users on the server.
    path.mkdir(parents=True, exist_ok=True)
    fd, probe = tempfile.mkstemp(dir=path, prefix=".probe-", suffix=".tmp")
    os.close(fd)
    os.unlink(probe)


def _make_fallback_dir(unwritable: Path, err: OSError) -> Path:
    """A fresh private cache dir (removed at exit), announced with a warning naming ``unwritable``."""
    fallback = Path(tempfile.mkdtemp(prefix="mmppi-cache-"))
    # Nothing else will ever find a randomly named cache, so keeping it would only leak disk space.
    atexit.register(shutil.rmtree, fallback, ignore_errors=True)
    warnings.warn(
        f"build cache dir {unwritable} is not writable ({err}); using {fallback} for this process",
        RuntimeWarning,
        stacklevel=3,
    )
    return fallback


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

    A cached library is returned only if it matches its manifest; a corrupt entry is rebuilt with a warning.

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
    if _entry_state(lib, key) == "ok":
        return lib
    with _locked(root / f"{stem}_{key}.lock"):
        # Another process may have completed the entry while this one waited for the lock.
        state = _entry_state(lib, key)
        if state == "ok":
            return lib
        if state == "corrupt":
            warnings.warn(
                f"build cache entry {lib} is corrupt (no manifest, or size or SHA-256 do not match it); "
                "rebuilding it",
                RuntimeWarning,
                stacklevel=2,
            )
        _compile(cc, flags, source, root / f"{stem}_{key}.c", lib, key)
    return lib


def _compile(cc: str, flags: tuple[str, ...], source: str, src: Path, lib: Path, key: str) -> None:
    """Write ``src``, compile it atomically onto ``lib``, then write ``lib``'s manifest atomically."""
    atomic_write(src, source)
    fd, tmp = tempfile.mkstemp(dir=lib.parent, prefix=lib.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        cmd = [cc, *flags, str(src), "-o", tmp, *C_LIBS]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise CompileError(
                f"compiling generated source {src} failed (exit {proc.returncode}):\n"
                f"$ {' '.join(cmd)}\n{proc.stderr.strip()}"
            )
        data = Path(tmp).read_bytes()
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    manifest = {"key": key, "size": len(data), "sha256": hashlib.sha256(data).hexdigest(), "command": cmd}
    atomic_write(_manifest_path(lib), json.dumps(manifest, indent=2) + "\n")


def _manifest_path(lib: Path) -> Path:
    """The manifest next to cached library ``lib``."""
    return lib.with_suffix(".json")


def _stat_signature(path: Path) -> tuple[int, int, int] | None:
    """``(inode, mtime_ns, size)`` of ``path``, or None if it cannot be stat-ed."""
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def _entry_state(lib: Path, key: str) -> str:
    """``"ok"``, ``"missing"`` (no library file) or ``"corrupt"`` (a library its manifest does not match)."""
    lib_sig = _stat_signature(lib)
    if lib_sig is None:
        return "missing"
    manifest_sig = _stat_signature(_manifest_path(lib))
    return "ok" if _entry_verified(str(lib), key, lib_sig, manifest_sig) else "corrupt"


@functools.cache
def _entry_verified(
    lib: str, key: str, lib_sig: tuple[int, int, int], manifest_sig: tuple[int, int, int] | None
) -> bool:
    """Whether ``lib``'s manifest exists, parses and matches ``key`` and the file's size and SHA-256."""
    # Both files' stat signatures are in the cache key: replacing, truncating or rewriting either re-checks.
    if manifest_sig is None:
        return False
    try:
        manifest = json.loads(_manifest_path(Path(lib)).read_text())
        data = Path(lib).read_bytes()
    except (OSError, ValueError):
        return False
    return (
        isinstance(manifest, dict)
        and manifest.get("key") == key
        and manifest.get("size") == len(data) == lib_sig[2]
        and manifest.get("sha256") == hashlib.sha256(data).hexdigest()
    )


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``path`` (created if missing) for the ``with`` block."""
    with open(path, "a") as f:
        if fcntl is not None:
            # Some network file systems refuse flock; builds stay atomic without it, only not serialized.
            with contextlib.suppress(OSError):
                fcntl.flock(f, fcntl.LOCK_EX)
        yield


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
