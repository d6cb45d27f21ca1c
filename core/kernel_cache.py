"""numba's on-disk cache of the compiled kernels, made stale by the modules they inline.

numba keys a cached function on its own source file only (modification time and
size). A kernel that inlines functions or constants of another module (``core.lanes``
inlines :mod:`core.kernels`, which inlines :mod:`core.vecmath`) is loaded from the
cache after that other module changed, and runs the old code: seen here as a 1e-3 rad
difference between the SIMD batch and the scalar run until the cache files were
deleted by hand (docs/engine.md). A branch switch, a rebase or an edit of
``kernels.py`` alone does it.

:func:`depends_on` extends the stamp numba stores with each cached function's index
(and compares on load) by a hash of the sources it inlines, so any change in them is
a cache miss and a recompilation. It uses numba's ``Cache`` internals (the
``_cache_file._source_stamp`` the index is checked against; numba 0.5x-0.6x); where
they are absent (caching disabled, another numba) it changes nothing.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import ModuleType
from typing import Any

from numba.core.registry import CPUDispatcher


def source_hash(*modules: ModuleType) -> str:
    """SHA-256 of the modules' source files, in order."""
    h = hashlib.sha256()
    for m in modules:
        h.update(Path(str(m.__file__)).read_bytes())
    return h.hexdigest()


def depends_on(namespace: dict[str, Any], *modules: ModuleType) -> int:
    """Make every cached numba function defined in ``namespace`` (a module's ``globals()``, called at
    the end of the module) stale when the source of any of ``modules`` changes; returns how many."""
    extra = ("inlines", source_hash(*modules))
    name = namespace["__name__"]
    done = 0
    for obj in list(namespace.values()):
        if not isinstance(obj, CPUDispatcher) or obj.py_func.__module__ != name:
            continue
        cache_file: Any = getattr(getattr(obj, "_cache", None), "_cache_file", None)
        stamp = getattr(cache_file, "_source_stamp", None)
        if cache_file is None or stamp is None:
            continue
        base = getattr(cache_file, "_own_stamp", stamp)  # a second call replaces, never nests
        cache_file._own_stamp = base
        cache_file._source_stamp = (base, extra)
        done += 1
    return done
