"""The compiled kernels' on-disk cache goes stale with the modules they inline (core.kernel_cache).

numba keys a cached function on its own file: a kernel loaded from the cache after a module it
inlines changed runs the old code. These run real interpreters on one cache directory and edit
the inlined module between them, as a branch switch would.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from core import brakes, hri_kernels, kernel_cache, kernels, lanes, vecmath

ROOT = Path(__file__).resolve().parents[2]

PART = "from numba import njit\n\n@njit(inline='always')\ndef part():\n    return {value}.0\n"
USER = textwrap.dedent("""
    from numba import njit
    import part
    {extend}

    @njit(cache=True)
    def whole():
        return part.part() + 0.5

    {register}
    print(whole())
""")


def run_whole(tmp: Path, value: int, extend: bool) -> float:
    (tmp / "part.py").write_text(PART.format(value=value))
    (tmp / "whole.py").write_text(
        USER.format(
            extend="from core import kernel_cache" if extend else "",
            register="kernel_cache.depends_on(globals(), part)" if extend else "",
        )
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp / "cache"), "PYTHONPATH": f"{tmp}{os.pathsep}{ROOT}"}
    out = subprocess.run([sys.executable, str(tmp / "whole.py")], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return float(out.stdout.split()[-1])


@pytest.mark.parametrize("extend", [False, True], ids=["numba alone", "with depends_on"])
def test_a_changed_inlined_module_recompiles_the_cached_kernel(tmp_path, extend):
    assert run_whole(tmp_path, 1, extend) == 1.5
    second = run_whole(tmp_path, 2, extend)
    if extend:
        assert second == 2.5  # the edit is seen
    else:
        assert second == 1.5  # the hazard itself: numba alone runs the old inlined code


def test_the_project_kernels_depend_on_what_they_inline():
    """Every cached kernel of the modules that inline others carries the hash of those sources."""
    cases = [
        (kernels, (vecmath,)),
        (hri_kernels.motor_learning, (hri_kernels.active_patient, kernels, vecmath)),
        (lanes, (kernels, vecmath)),
        (brakes, (kernels, vecmath)),
        (
            hri_kernels,
            (kernels, vecmath, hri_kernels.active_patient, hri_kernels.impedance, hri_kernels.motor_learning),
        ),
    ]
    for module, deps in cases:
        want = ("inlines", kernel_cache.source_hash(*deps))
        cached = [
            obj
            for obj in vars(module).values()
            if getattr(obj, "_cache", None) is not None
            and hasattr(obj._cache, "_cache_file")
            and obj.py_func.__module__ == module.__name__
        ]
        assert cached, module.__name__
        for obj in cached:
            assert obj._cache._cache_file._source_stamp[1] == want, (module.__name__, obj.py_func.__name__)
