"""The hand-written C reference loop (``cgpd.c``): built with the system compiler, run, timed.

:func:`build` compiles ``cgpd.c`` into a directory of the caller's (a temporary one at bench
time) and returns the executable, or ``None`` with the reason when no compiler is present, so
``python -m bench`` can print a note instead of failing. :func:`run_cgpd` feeds it the leg's
constants (from :class:`bench.models.NumpyLeg`, the peer written from docs/design.md) and returns
its best wall time and the motion it computed, to be compared with ours.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from bench.models import NumpyLeg

SOURCE = Path(__file__).with_name("cgpd.c")
#: What a C programmer would type; -march=native lets gcc use the machine's vector units too.
FLAGS = ("-O3", "-march=native")


def compiler() -> str | None:
    """The system C compiler: ``$CC``, else ``gcc``, else ``cc`` (``None`` when none is on PATH)."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def build(directory: str | os.PathLike) -> tuple[Path | None, str]:
    """Compile ``cgpd.c`` into ``directory``; returns (executable, description) or (None, why not)."""
    cc = compiler()
    if cc is None:
        return None, "no C compiler on PATH (set CC, or install gcc): the C anchor is skipped"
    exe = Path(directory) / "cgpd"
    cmd = [cc, *FLAGS, "-o", str(exe), str(SOURCE), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return None, f"{Path(cc).name} failed to build {SOURCE.name}: {proc.stderr.strip()[:300]}"
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()
    return exe, f"{version[0] if version else Path(cc).name}, {' '.join(FLAGS)}"


def run_cgpd(
    exe: Path, leg: NumpyLeg, amplitude, omega: float, offset, duration: float, dt: float, repeats: int
) -> tuple[float, np.ndarray]:
    """Run the C loop (CGPD of ``leg`` tracking offset + amplitude sin(omega t), from rest at q = 0)
    ``repeats`` times; returns (best wall time of one run [s], q at every step (n + 1, 3))."""
    n = int(round(duration / dt))
    A, B, C, D, E, F, rotor = leg._consts
    values = [
        n,
        dt,
        repeats,
        float(leg.Kp[0, 0]),
        float(leg.Kd[0, 0]),
        A,
        B,
        C,
        D,
        E,
        F,
        *rotor,
        *leg._gplant,
        *leg._gconsts,
        *amplitude,
        omega,
        *offset,
    ]
    out = exe.with_suffix(".q.bin")
    proc = subprocess.run(
        [str(exe), str(out)],
        input=" ".join(repr(float(v)) if not isinstance(v, int) else str(v) for v in values),
        capture_output=True,
        text=True,
        check=True,
    )
    q = np.fromfile(out, dtype=np.float64).reshape(n + 1, 3)
    return float(proc.stdout.split()[0]), q
