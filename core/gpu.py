"""The batch on a CUDA device: detection, and the design of the kernel (not yet written).

:func:`available` says whether numba can see a CUDA device (numba.cuda, part of numba: no new
dependency) and why not. ``simulate_batch(engine="cuda")`` reaches :func:`integrate_cuda`, which
refuses cleanly with that reason; ``engine="auto"`` never picks the GPU, so a machine without one
(this one, CI) runs the CPU engines unchanged.

Design, for a machine that has a device:

* One CUDA thread per run. The SIMD engine's structure of arrays (:mod:`core.lanes`: row r of a
  lane group holds component r of every run) is already the layout a GPU wants: thread ``b``
  reads ``W[r * B + b]``, so a warp's loads of one component are one coalesced transaction.
* The same physics: the laws and the plant are the scalar path's inlined functions
  (:func:`core.kernels._stage`); compiled with ``numba.cuda.jit(device=True)`` from the same
  Python source, with :mod:`core.vecmath`'s call-free ``exp`` / ``sincos`` (the device's libdevice
  would do too). Records go to device arrays of shape (B, records, ...) copied back once.
* Agreement: the same test as the SIMD engine (``tests/core/test_lanes.py``: 1e-12 rad of the
  bit-exact scalar path on every law, plant part, control mode and trip), run only where
  :func:`available` is true.
* Worth it from a few thousand runs on (a launch and the copies cost milliseconds); the fuzzy
  law's 75 consequents per run are registers and local memory, its rule loops uniform across
  threads (no divergence).
"""

from __future__ import annotations


def available() -> tuple[bool, str]:
    """(True, device name) when numba sees a CUDA device, else (False, why not)."""
    try:
        from numba import cuda
    except ImportError as exc:  # numba without its CUDA target
        return False, f"numba.cuda is not importable ({exc})"
    try:
        if not cuda.is_available():
            return False, "no CUDA device or driver visible to numba.cuda"
        name = cuda.get_current_device().name
        return True, name.decode() if isinstance(name, bytes) else str(name)
    except Exception as exc:  # a broken driver installation reports itself by raising
        return False, f"numba.cuda failed to query the device ({exc})"


def integrate_cuda(*args) -> None:
    """``simulate_batch(engine="cuda")``: refuses with the reason (no device here; the kernel is the
    design of the module docstring, not written yet). Same arguments as
    :func:`core.kernels.integrate_batch`."""
    ok, why = available()
    if not ok:
        raise RuntimeError(f"engine 'cuda': {why}; use engine='simd' or 'auto' (the CPU)")
    raise RuntimeError(
        f"engine 'cuda': a device is visible ({why}) but the CUDA kernel is not written yet "
        f"(design in core/gpu.py); use engine='simd'"
    )
