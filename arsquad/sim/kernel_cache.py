"""numba's on-disk cache of arsquad's compiled kernels: kept in step with the sources, warmed ahead.

numba caches each compiled function beside its source (`__pycache__`, or under NUMBA_CACHE_DIR)
and rebuilds an entry when its own file changes or the CPU or numba version differ; it does not
notice when a function it calls, in another file, changed (the fused rollout compiles the
physics of sim/dynamics.py into its own entry). So every kernel module calls `guard()` before
anything is compiled: it fingerprints the kernel sources, numba's version and the CPU, and when the
fingerprint differs from the one stored with the cache it removes the cached entries of every
kernel module, so that they are rebuilt (a cache from another machine, another numba or older
sources is rebuilt, never loaded). `python -m arsquad.warmup` (run by tools/setup.sh) then compiles
them all once, so that the first `arsquad train` or `arsquad eval` loads them instead.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent
# every module holding numba kernels (compiled with cache=True) or code compiled into them (borrow's intrinsics)
KERNEL_MODULES = ("sim/borrow.py", "sim/dynamics.py", "sim/control.py", "tasks/kernels.py", "ars/fused.py", "envs/kernels.py")
STAMP_NAME = "arsquad-kernels.stamp"  # the fingerprint the cached entries were built for
WARM_NAME = "arsquad-kernels.warm"  # written by the warm-up once every kernel is in the cache
_checked = False


def fingerprint() -> str:
    """A digest of what the cached machine code depends on: the kernel sources, numba and
    llvmlite versions, Python, and the host CPU."""
    import llvmlite
    import numba
    from llvmlite import binding

    h = hashlib.sha256()
    for part in (numba.__version__, llvmlite.__version__, sys.version, platform.machine(), binding.get_host_cpu_name(),
                 binding.get_host_cpu_features().flatten()):  # fmt: skip
        h.update(part.encode() + b"\0")
    for rel in KERNEL_MODULES:
        h.update((PACKAGE / rel).read_bytes())
    return h.hexdigest()


def cache_dirs() -> list[Path]:
    """Where numba keeps the cache of each kernel module, found by numba's own locators (in the
    order numba tries them: NUMBA_CACHE_DIR, the source's __pycache__, the user-wide cache)."""
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    dirs = []
    for rel in KERNEL_MODULES:
        source = PACKAGE / rel
        found = source.parent / "__pycache__"
        for locator_class in getattr(impl, "_locator_classes", ()):
            locator = locator_class.from_function(fingerprint, str(source))
            if locator is not None:
                found = Path(locator.get_cache_path())
                break
        dirs.append(found)
    return dirs


def _stamp_path() -> Path:
    return cache_dirs()[0] / STAMP_NAME


def is_current() -> bool:
    """The cache's entries were built for these sources, this numba and this CPU."""
    try:
        return _stamp_path().read_text() == fingerprint()
    except OSError:
        return False


def is_warm() -> bool:
    """The warm-up compiled every kernel for the current fingerprint (a process that used only
    some kernels leaves the cache current but not warm)."""
    try:
        return is_current() and _stamp_path().with_name(WARM_NAME).read_text() == fingerprint()
    except OSError:
        return False


def mark_warm() -> None:
    _write_atomic(_stamp_path().with_name(WARM_NAME), fingerprint())


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def clear() -> int:
    """Remove the cached entries of every kernel module; returns how many files went."""
    stems = {Path(rel).stem for rel in KERNEL_MODULES}
    removed = 0
    try:
        _stamp_path().with_name(WARM_NAME).unlink()
    except OSError:
        pass
    for d in cache_dirs():
        if not d.is_dir():
            continue
        for f in d.iterdir():
            if f.suffix in (".nbi", ".nbc") and f.name.split(".", 1)[0] in stems:
                try:
                    f.unlink()
                    removed += 1
                except OSError:
                    pass  # another process removed it first
    return removed


def guard() -> None:
    """Once per process, before any kernel runs: drop a cache that does not match the sources,
    numba or this CPU (numba then compiles afresh and caches the new code)."""
    global _checked
    if _checked:
        return
    _checked = True
    try:
        want = fingerprint()
        stamp = _stamp_path()
        if stamp.is_file() and stamp.read_text() == want:
            return
        clear()
        _write_atomic(stamp, want)
    except OSError:
        pass  # a read-only install: numba falls back to compiling in memory
