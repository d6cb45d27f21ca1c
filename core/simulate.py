"""Fixed-step RK4 simulation of controller + plant, single runs, batches and live stepping.

Defaults are the paper's setting: the ideal rigid body (``plant=None``),
continuous-time control (``control_rate=None``: the controller is evaluated at
every RK4 stage, like Simulink's continuous blocks), the leg at rest at q = 0,
and ``dt = 0.25 ms``. That step is needed: with the paper's CGPD gains the
ankle loop has a time constant of I3/Kd ≈ 0.18 ms (Kd/I3 ≈ 5 500 1/s), and
explicit RK4 is only stable for |λ dt| < 2.79 — at 1 ms it diverges (see
:mod:`core.stability`, which refuses such combinations before they run).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Sequence

import numpy as np

from core import kernels
from core.control import Controller
from core.plant import Plant
from core.trajectory import Trajectory

if TYPE_CHECKING:
    from core.brakes import CoastResult

DEFAULT_DT = 2.5e-4
NOISE_BLOCK = 4096
#: Steps per kernel call in :func:`simulate` (its reference grid, 1.2 MB, stays in cache).
CHUNK_STEPS = 8192
TRIP_CAUSES = {
    kernels.TRIP_NONFINITE: "non_finite",
    kernels.TRIP_POSITION: "position_limit",
    kernels.TRIP_VELOCITY: "velocity_limit",
    kernels.TRIP_TORQUE: "torque_limit",
    kernels.TRIP_TRACKING: "tracking_error",
}


@dataclass(frozen=True)
class Limits:
    """Per-joint limits checked inside the compiled loop at every control instant.

    ``q_min``/``q_max`` [rad] (joint coordinates), ``qd_max`` [rad/s], ``tau_max``
    [N m] (commanded torque), ``e_max`` [rad] (|q_d - q|). ``inf`` leaves a limit
    unchecked; non-finite state is always a trip.
    """

    q_min: Sequence[float] | np.ndarray = (-np.inf, -np.inf, -np.inf)
    q_max: Sequence[float] | np.ndarray = (np.inf, np.inf, np.inf)
    qd_max: Sequence[float] | np.ndarray = (np.inf, np.inf, np.inf)
    tau_max: Sequence[float] | np.ndarray = (np.inf, np.inf, np.inf)
    e_max: Sequence[float] | np.ndarray = (np.inf, np.inf, np.inf)

    def pack(self) -> np.ndarray:
        """[q_min, q_max, qd_max, tau_max, e_max] as 15 floats."""
        out = []
        for name in ("q_min", "q_max", "qd_max", "tau_max", "e_max"):
            arr = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,))
            if np.any(np.isnan(arr)):
                raise ValueError(f"{name}: NaN is not a limit")
            out.append(arr)
        return np.concatenate(out)


@dataclass(frozen=True)
class LoopTrip:
    """A limit the state crossed: ``cause`` (see ``TRIP_CAUSES``), ``joint``, time, value, limit."""

    cause: str
    joint: int
    t: float
    value: float
    limit: float


@dataclass
class SimulationResult:
    """Recorded trajectories; arrays have one row per record (time ``t``)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    tau: np.ndarray  #: commanded torque [N m]
    tau_joint: np.ndarray  #: torque delivered at the joint (motor) [N m]
    current: np.ndarray  #: motor current [A] (0 without motors)
    voltage: np.ndarray  #: motor voltage [V] (0 without motors)
    theta: np.ndarray  #: adaptive parameters (n, 0 for the PD laws)
    controller: str = ""
    dt: float = DEFAULT_DT
    control_rate: float | None = None
    trip: LoopTrip | None = None
    #: LuGre bristle deflections [rad] (n, 3) when the plant models stiction, else (n, 0)
    bristle: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def error(self) -> np.ndarray:
        """Tracking error e = q_d - q [rad] (the paper's sign)."""
        return self.q_ref - self.q

    @property
    def error_rate(self) -> np.ndarray:
        """de = qd_d - qd [rad/s]."""
        return self.qd_ref - self.qd

    def __len__(self) -> int:
        return self.t.size


def _ctrl_every(dt: float, control_rate: float | None) -> int:
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number of seconds, got {dt}")
    if control_rate is None:
        return 0
    if not (np.isfinite(control_rate) and control_rate > 0):
        raise ValueError(f"control_rate: must be a positive rate in Hz, got {control_rate}")
    ratio = 1.0 / (control_rate * dt)
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-6 * ratio:
        raise ValueError(
            f"control_rate: the control period 1/{control_rate} s must be a whole number of steps dt = {dt} s"
        )
    return n


def state_size(controller: Controller, plant: Plant) -> int:
    """Length of the kernel's state vector: q, qd, current (9), the controller's adaptive
    parameters, then the plant's friction states (LuGre bristles, relaxed at the start)."""
    return 9 + controller.theta.size + plant.n_friction_states


def _initial_state(controller: Controller, plant: Plant, q0, qd0) -> np.ndarray:
    x = np.zeros(state_size(controller, plant))
    x[0:3] = np.broadcast_to(np.asarray(q0, dtype=float), (3,))
    x[3:6] = np.broadcast_to(np.asarray(qd0, dtype=float), (3,))
    x[9 : 9 + controller.theta.size] = controller.theta
    if not np.all(np.isfinite(x)):
        raise ValueError("q0/qd0: initial state must be finite")
    return x


@lru_cache(maxsize=128)
def _noise_block(seed: int, block: int) -> np.ndarray:
    """Standard-normal block ``block`` of run ``seed`` (cached: a live run asks for the same
    block on every tick; 128 blocks of 4096 x 3 hold about 12 MB)."""
    out = np.random.default_rng([seed, block]).standard_normal((NOISE_BLOCK, 3))
    out.flags.writeable = False
    return out


def encoder_noise(plant: Plant, seed: int, first_step: int, n: int) -> np.ndarray:
    """Encoder noise for steps ``first_step .. first_step + n - 1``, shape (n, 3);
    one row of zeros when the plant's encoder adds none (the compiled loop holds
    a one-row array at every step).

    Drawn in fixed blocks keyed by (seed, block index), so any split of a run
    into chunks sees the same noise (reproducible, chunk-independent).
    """
    if plant.encoder is None or not np.any(np.asarray(plant.encoder.noise_std) > 0) or n == 0:
        return np.zeros((1, 3))
    b0, b1 = first_step // NOISE_BLOCK, (first_step + n - 1) // NOISE_BLOCK
    blocks = [_noise_block(seed, b) for b in range(b0, b1 + 1)]
    allnoise = np.concatenate(blocks)
    start = first_step - b0 * NOISE_BLOCK
    return allnoise[start : start + n] * plant.encoder.noise_std


def _grids(reference: Trajectory, plant: Plant, step0: int, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference and disturbance on the half-step grid of steps ``step0 .. step0 + n``
    (the disturbance is one row of zeros when the plant has none).

    Times are computed from the absolute half-step index, so a run split into
    chunks sees bit-identical reference values."""
    th = 0.5 * dt * (2 * step0 + np.arange(2 * n + 1))
    ref = np.ascontiguousarray(reference.sample(th), dtype=float)
    if ref.shape != (th.size, 9):
        raise ValueError(f"reference: sample() returned shape {ref.shape}, expected ({th.size}, 9)")
    if not plant.disturbances:
        return ref, np.zeros((1, 3))
    return ref, np.ascontiguousarray(plant.disturbance_torque(th))


def _encoder_key(plant: Plant) -> np.ndarray:
    e = plant.encoder
    return np.zeros(0) if e is None else np.concatenate([e.resolution, e.noise_std, [e.velocity_filter]])


def _check_setup(controller: Controller, plant: Plant, ctrl_every: int) -> None:
    if plant.encoder is not None and ctrl_every == 0:
        raise ValueError("control_rate: an encoder model needs sampled control; give control_rate in Hz")


def _record_steps(count: int, record_every: int, status: np.ndarray) -> np.ndarray:
    """Local step index of each record one kernel call wrote (a trip step is the last)."""
    idx = np.arange(abs(int(count))) * record_every
    if status[0] != kernels.TRIP_NONE:
        idx[-1] = status[2]
    return idx


def _record_buffers(n_rec: int, n_x: int, plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kernel's record buffers (out_x, out_tau, out_aux, out_ref), carved from one block.

    One allocation instead of four: numpy backs a block of 4 MiB or more with
    transparent huge pages, so filling 40 000 records costs a few page faults
    instead of about two thousand (1.6 ms -> 0.25 ms measured, more than the
    rest of the bookkeeping).
    """
    n_aux = _aux_rows(plant, n_rec)
    sizes = (n_rec * n_x, n_rec * 3, n_aux * 6, n_rec * 9)
    block = np.empty(sum(sizes))
    cuts = np.cumsum((0,) + sizes)
    x, tau, aux, ref = (block[a:b] for a, b in zip(cuts[:-1], cuts[1:]))
    return x.reshape(n_rec, n_x), tau.reshape(n_rec, 3), aux.reshape(n_aux, 6), ref.reshape(n_rec, 9)


def _aux_rows(plant: Plant, n_rec: int) -> int:
    """Rows of the [tau_joint, voltage] record buffer: none without a motor model (the joint
    torque is then the commanded torque and the voltage zero; nothing to record)."""
    return n_rec if plant.motor is not None else 0


def _integrate_span(
    args: tuple,
    reference: Trajectory,
    plant: Plant,
    seed: int,
    step0: int,
    n: int,
    dt: float,
    ctrl_every: int,
    record_every: int,
    include_end: bool,
    limits: np.ndarray,
    out_x: np.ndarray,
    out_tau: np.ndarray,
    out_aux: np.ndarray,
    out_ref: np.ndarray,
    status: np.ndarray,
) -> np.ndarray:
    """Steps ``step0 .. step0 + n`` in one kernel call (``args`` = flags, packed vectors, x, mem),
    records written from row 0 of the ``out_*`` buffers; returns the records' absolute steps."""
    ref, dist = _grids(reference, plant, step0, dt, n)
    noise = encoder_noise(plant, seed, step0, n + 1)
    count = kernels.integrate(
        *args,
        ref,
        dist,
        noise,
        dt,
        n,
        ctrl_every,
        record_every,
        include_end,
        limits,
        out_x,
        out_tau,
        out_aux,
        out_ref,
        status,
    )
    return step0 + _record_steps(count, record_every, status)


def _result(controller, steps, x, tau, aux, rows, dt, control_rate, status, limits) -> SimulationResult:
    """The records (absolute ``steps``, kernel outputs ``x``, ``tau``, ``aux``, ``rows``) as a
    :class:`SimulationResult`."""
    n = steps.size
    trip = None
    if status[0] != kernels.TRIP_NONE:
        trip = _trip(status, x[n - 1], tau[n - 1], rows[n - 1], steps[n - 1] * dt, limits)
    if len(aux):
        tau_joint, voltage = aux[:n, 0:3], aux[:n, 3:6]
    else:  # ideal torque sources (see _aux_rows)
        tau_joint, voltage = tau[:n], np.zeros((n, 3))
    # Views into the run's own output buffers (no copies: nothing else holds them).
    return SimulationResult(
        t=steps * dt,
        q=x[:n, 0:3],
        qd=x[:n, 3:6],
        q_ref=rows[:n, 0:3],
        qd_ref=rows[:n, 3:6],
        qdd_ref=rows[:n, 6:9],
        tau=tau[:n],
        tau_joint=tau_joint,
        current=x[:n, 6:9],
        voltage=voltage,
        theta=x[:n, 9 : 9 + controller.theta.size],
        bristle=x[:n, 9 + controller.theta.size :],
        controller=controller.name,
        dt=dt,
        control_rate=control_rate,
        trip=trip,
    )


def _trip(status, x, tau, ref, t, limits: np.ndarray) -> LoopTrip:
    code, j = int(status[0]), int(status[1])
    cause = TRIP_CAUSES[code]
    q, qd = x[0:3], x[3:6]
    if code == kernels.TRIP_POSITION:
        value = q[j]
        limit = limits[j] if q[j] < limits[j] else limits[3 + j]
    elif code == kernels.TRIP_VELOCITY:
        value, limit = qd[j], limits[6 + j]
    elif code == kernels.TRIP_TORQUE:
        value, limit = tau[j], limits[9 + j]
    elif code == kernels.TRIP_TRACKING:
        value, limit = ref[j] - q[j], limits[12 + j]
    else:
        value, limit = float("nan"), float("nan")
    return LoopTrip(cause=cause, joint=j, t=float(t), value=float(value), limit=float(limit))


def simulate(
    controller: Controller,
    reference: Trajectory,
    duration: float,
    *,
    plant: Plant | None = None,
    dt: float = DEFAULT_DT,
    control_rate: float | None = None,
    q0: Sequence[float] | np.ndarray | float = 0.0,
    qd0: Sequence[float] | np.ndarray | float = 0.0,
    seed: int = 0,
    record_every: int = 1,
    limits: Limits | None = None,
    check: bool = True,
) -> SimulationResult:
    """Simulate ``controller`` tracking ``reference`` on ``plant`` for ``duration`` seconds.

    By default the combination is first passed through
    :func:`core.stability.check_stability` (about the rest pose and the reference's planned
    states) and an unstable one is refused with
    :class:`~core.stability.UnstableConfiguration` naming the remedy, instead of returning
    NaN metrics. A refusal rather than a warning: a warning is printed once per call site
    (a loop over gains would show the first only) and the NaN result would still flow into
    tables and means; refusing costs nothing for a stable run, and ``check=False`` runs an
    unstable one on purpose (to show the divergence).

    Parameters
    ----------
    controller
        :class:`~core.control.CGPD`, :class:`~core.control.IDPD` or
        :class:`~core.control.AdaptiveFuzzy`; its adaptive state starts from
        ``controller.theta`` and is left unchanged (the run is pure).
    reference
        Any :class:`~core.trajectory.Trajectory`.
    plant
        What is integrated; ``None`` is the ideal rigid body of Table 1.
    dt
        RK4 step [s]. control_rate: ``None`` for continuous-time control,
        else the sampling rate [Hz] (zero-order hold); 1/control_rate must be a
        multiple of dt.
    record_every
        Keep every n-th step (``record_every * dt`` between records); the final
        instant is recorded only when ``record_every`` divides the step count.
    limits
        Optional :class:`Limits`; the run stops at the first crossing (``result.trip``).
    check
        Run the stability check first and refuse an unstable combination (default).
    """
    plant = plant if plant is not None else Plant()
    ce = _ctrl_every(dt, control_rate)
    _check_setup(controller, plant, ce)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: must be a positive number of seconds, got {duration}")
    if record_every < 1:
        raise ValueError(f"record_every: must be >= 1, got {record_every}")
    if check:
        from core.stability import refuse_unstable  # core.stability builds on this module

        refuse_unstable(controller, plant, dt=dt, control_rate=control_rate, reference=reference)
    n = int(round(duration / dt))
    x = _initial_state(controller, plant, q0, qd0)
    mem = np.zeros(kernels.MEM_SIZE)
    lim = (limits or Limits()).pack()
    n_rec = n // record_every + 2
    out_x, out_tau, out_aux, out_ref = _record_buffers(n_rec, x.size, plant)
    steps = np.empty(n_rec, dtype=np.int64)
    status = np.zeros(3, dtype=np.int64)
    args = (*controller.flags(), controller.pack(), plant.pack(), *plant.flags(), x, mem)
    # In chunks whose lengths are whole control and record periods: the chunk's reference grid stays
    # in cache and a long run needs no grid of its full length; chunked equals one call bit for bit.
    granule = int(np.lcm(max(ce, 1), record_every))
    chunk = max(1, CHUNK_STEPS // granule) * granule
    step = rec = 0
    while True:
        m = min(chunk, n - step)
        last = step + m == n
        done = _integrate_span(
            args,
            reference,
            plant,
            seed,
            step,
            m,
            dt,
            ce,
            record_every,
            last,
            lim,
            out_x[rec:],
            out_tau[rec:],
            out_aux[rec:],
            out_ref[rec:],
            status,
        )
        steps[rec : rec + done.size] = done
        rec += done.size
        if last or status[0] != kernels.TRIP_NONE:
            break
        step += m
    res = _result(controller, steps[:rec], out_x, out_tau, out_aux, out_ref, dt, control_rate, status, lim)
    if check and res.trip is not None and res.trip.cause == "non_finite":
        # The check linearises about the rest pose and the planned motion; a transient far faster than
        # planned (a stiff step into LuGre stiction's sliding regime, say) can still leave RK4's range.
        warnings.warn(
            f"simulate: the run diverged (non-finite state at t = {res.trip.t:.4g} s) although the "
            f"stability check accepted it about the planned motion: the transient left the linearised "
            f"range; use a smaller dt or lower gains",
            RuntimeWarning,
            stacklevel=2,
        )
    return res


@dataclass
class BatchResult:
    """Stacked results of :func:`simulate_batch`: arrays of shape (batch, records, ...)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    q_ref: np.ndarray
    counts: np.ndarray
    results: list[SimulationResult] = field(default_factory=list)

    @property
    def error(self) -> np.ndarray:
        return self.q_ref[None] - self.q


def simulate_batch(
    controllers: Sequence[Controller],
    reference: Trajectory,
    duration: float,
    *,
    plants: Sequence[Plant] | Plant | None = None,
    dt: float = DEFAULT_DT,
    control_rate: float | None = None,
    q0: np.ndarray | float = 0.0,
    qd0: np.ndarray | float = 0.0,
    seed: int = 0,
    record_every: int = 1,
    limits: Limits | None = None,
    keep_results: bool = True,
    engine: str = "auto",
) -> BatchResult:
    """Many parameter sets at once, in parallel (numba ``prange``) on the same reference.

    Row b uses ``controllers[b]``, ``plants[b]`` (or one shared plant) and initial
    state ``q0[b]`` (or one shared). All controllers must be of one class.

    ``engine``: ``"simd"`` runs 8 rows per group of vector lanes (:mod:`core.lanes`),
    several times the throughput; a row then agrees with :func:`simulate` to the last
    bits (vector ``exp``/``sin``/``cos``: <= 1e-12 rad, docs/engine.md). ``"scalar"``
    runs each row through the single run's own compiled loop and equals
    :func:`simulate` bit for bit. ``"cuda"`` runs on a CUDA device when one is visible
    (:mod:`core.gpu`). ``"auto"`` (default) is ``"simd"`` for a batch of at least one
    lane group of a PD law and ``"scalar"`` otherwise (the fuzzy law's rule loops do
    not vectorise: there the lanes bring no speed).
    """
    B = len(controllers)
    if B == 0:
        raise ValueError("controllers: need at least one")
    kinds = {c.kind for c in controllers}
    if len(kinds) != 1:
        raise ValueError("controllers: a batch needs controllers of one class")
    if plants is None or isinstance(plants, Plant):
        plants = [plants if plants is not None else Plant()] * B
    if len(plants) != B:
        raise ValueError(f"plants: expected {B}, got {len(plants)}")
    ce = _ctrl_every(dt, control_rate)
    for p in plants:
        _check_setup(controllers[0], p, ce)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: must be a positive number of seconds, got {duration}")
    n = int(round(duration / dt))
    ref, dist = _grids(reference, plants[0], 0, dt, n)
    if any(p.disturbances != plants[0].disturbances for p in plants):
        raise ValueError("plants: a batch shares one disturbance schedule")
    if any(tuple(f is None for f in p.flags()) != tuple(f is None for f in plants[0].flags()) for p in plants):
        raise ValueError("plants: a batch needs plants that model the same parts (motor, friction, spasticity)")
    if any(not np.array_equal(_encoder_key(p), _encoder_key(plants[0])) for p in plants):
        raise ValueError("plants: a batch shares one encoder model (noise)")
    q0a = np.broadcast_to(np.asarray(q0, dtype=float), (B, 3))
    qd0a = np.broadcast_to(np.asarray(qd0, dtype=float), (B, 3))
    X = np.stack([_initial_state(c, plants[b], q0a[b], qd0a[b]) for b, c in enumerate(controllers)])
    C = np.stack([c.pack() for c in controllers])
    PP = np.stack([p.pack() for p in plants])
    MEM = np.zeros((B, kernels.MEM_SIZE))
    noise = encoder_noise(plants[0], seed, 0, n + 1)
    lim = (limits or Limits()).pack()
    n_rec = n // record_every + 2
    out_x = np.empty((B, n_rec, X.shape[1]))
    out_tau = np.empty((B, n_rec, 3))
    out_aux = np.empty((B, _aux_rows(plants[0], n_rec), 6))
    out_ref = np.empty((B, n_rec if keep_results else 0, 9))
    status = np.zeros((B, 3), dtype=np.int64)
    counts = np.zeros(B, dtype=np.int64)
    if engine == "auto":
        from core.lanes import LANES

        engine = "simd" if B >= LANES and controllers[0].kind != kernels.FUZZY_KIND else "scalar"
    run = _BATCH_ENGINES.get(engine)
    if run is None:
        raise ValueError(f"engine: expected one of {sorted(_BATCH_ENGINES)}, got {engine!r}")
    run()(
        *controllers[0].flags(),
        C,
        PP,
        *plants[0].flags(),
        X,
        MEM,
        ref,
        dist,
        noise,
        dt,
        n,
        ce,
        record_every,
        True,
        lim,
        out_x,
        out_tau,
        out_aux,
        out_ref,
        status,
        counts,
    )
    results = []
    if keep_results:
        results = [
            _result(
                controllers[b],
                _record_steps(counts[b], record_every, status[b]),
                out_x[b],
                out_tau[b],
                out_aux[b],
                out_ref[b],
                dt,
                control_rate,
                status[b],
                lim,
            )
            for b in range(B)
        ]
    m = int(np.abs(counts).min())
    idx = np.arange(m) * record_every
    return BatchResult(
        t=idx * dt,
        q=out_x[:, :m, 0:3],
        qd=out_x[:, :m, 3:6],
        tau=out_tau[:, :m],
        q_ref=ref[2 * idx, 0:3],
        counts=counts,
        results=results,
    )


def _simd_engine():
    from core import lanes

    return lanes.integrate_lanes


def _cuda_engine():
    from core import gpu

    return gpu.integrate_cuda


#: The batch engines by name (see :func:`simulate_batch`); each returns the kernel, imported on first use.
_BATCH_ENGINES = {"scalar": lambda: kernels.integrate_batch, "simd": _simd_engine, "cuda": _cuda_engine}


class LiveSimulation:
    """A simulation advanced chunk by chunk (the session runner's engine).

    ``advance(seconds)`` integrates whole control periods and returns the new
    records; a run split into chunks equals one :func:`simulate` call exactly
    (same compiled loop, controller memory and noise carried across chunks).
    After a limit trip (``self.trip``) further advances raise ``RuntimeError``
    until :meth:`set_reference` and :meth:`clear_trip` are called by the
    supervisor, which decides what happens next.
    """

    def __init__(
        self,
        controller: Controller,
        reference: Trajectory,
        *,
        plant: Plant | None = None,
        dt: float = DEFAULT_DT,
        control_rate: float | None = None,
        q0: Sequence[float] | float = 0.0,
        qd0: Sequence[float] | float = 0.0,
        seed: int = 0,
        record_every: int | None = None,
        limits: Limits | None = None,
    ) -> None:
        self.controller = controller
        self.reference = reference
        self.plant = plant if plant is not None else Plant()
        self.dt = dt
        self.control_rate = control_rate
        self.ctrl_every = _ctrl_every(dt, control_rate)
        _check_setup(controller, self.plant, self.ctrl_every)
        self.record_every = record_every if record_every is not None else max(self.ctrl_every, 1)
        if self.record_every < 1:
            raise ValueError(f"record_every: must be >= 1, got {self.record_every}")
        self.granule = int(np.lcm(max(self.ctrl_every, 1), self.record_every))
        self.seed = seed
        self.limits = limits or Limits()
        self._lim = self.limits.pack()
        self.x = _initial_state(controller, self.plant, q0, qd0)
        self.mem = np.zeros(kernels.MEM_SIZE)
        self.step = 0
        self.trip: LoopTrip | None = None
        self.drive_cut = False  #: after :meth:`coast`: the drive is off for good
        self._packed = (controller.pack(), self.plant.pack())

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.step * self.dt

    @property
    def q(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.x[3:6].copy()

    def set_reference(self, reference: Trajectory) -> None:
        """Track a new reference from now on (evaluated at absolute simulated time)."""
        self.reference = reference

    def set_limits(self, limits: Limits) -> None:
        """Replace the per-step limits."""
        self.limits = limits
        self._lim = limits.pack()

    def set_plant(self, plant: Plant) -> None:
        """Replace the plant (e.g. to add a disturbance) from now on."""
        _check_setup(self.controller, plant, self.ctrl_every)
        self.plant = plant
        self._packed = (self._packed[0], plant.pack())

    def clear_trip(self) -> None:
        """Acknowledge a trip so that stepping may continue (the supervisor's decision)."""
        self.trip = None

    def advance(self, seconds: float) -> SimulationResult:
        """Integrate about ``seconds`` (rounded to whole control/record periods, at least one)."""
        if self.trip is not None:
            raise RuntimeError(f"simulation tripped ({self.trip.cause}); the supervisor must handle it first")
        if self.drive_cut:
            raise RuntimeError("the drive was cut: the simulation cannot be advanced under control again")
        if not (np.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds: must be positive, got {seconds}")
        n = max(1, int(round(seconds / (self.dt * self.granule)))) * self.granule
        out_x, out_tau, out_aux, out_ref = _record_buffers(n // self.record_every + 2, self.x.size, self.plant)
        status = np.zeros(3, dtype=np.int64)
        args = (*self.controller.flags(), self._packed[0], self._packed[1], *self.plant.flags(), self.x, self.mem)
        steps = _integrate_span(
            args,
            self.reference,
            self.plant,
            self.seed,
            self.step,
            n,
            self.dt,
            self.ctrl_every,
            self.record_every,
            False,
            self._lim,
            out_x,
            out_tau,
            out_aux,
            out_ref,
            status,
        )
        res = _result(
            self.controller, steps, out_x, out_tau, out_aux, out_ref, self.dt, self.control_rate, status, self._lim
        )
        if res.trip is not None:
            self.trip = res.trip
            self.step += int(status[2])
            # x already holds the state at the trip step (the loop stopped there).
        else:
            self.step += n
        self.controller.theta = self.x[9 : 9 + self.controller.theta.size].copy()
        return res

    def coast(self, seconds: float, cut_at: float | None = None) -> "CoastResult":
        """The leg after a drive cut at ``cut_at`` (default now): ``seconds`` of zero motor torque, the
        plant's external torques and its holding brakes (:func:`core.brakes.coast`). The simulation ends
        there: it cannot be advanced under control again."""
        from core.brakes import coast

        th = self.controller.theta.size
        xs = np.concatenate([self.x[0:9], self.x[9 + th :]])
        res = coast(self.plant, xs, self.t, seconds, self.dt, self.record_every, cut_at=cut_at)
        self.x[0:9] = res.x[0:9]
        self.x[9 + th :] = res.x[9:]
        self.step += int(round(seconds / self.dt))
        self.drive_cut = True
        return res
