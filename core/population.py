"""A population of patients instead of one: how each controller fares across people.

:func:`sample_patients` draws patients; :func:`run_population` runs every
controller on every patient through :func:`core.simulate.simulate_batch` (the
``patient`` scenario: the patient's leg strapped to the robot, friction,
spasticity, 1 kHz sampled control with encoder noise; ideal torque sources, so
the tracking shows what the *controller* does and the drive is judged apart by
:mod:`core.feasibility`), and :func:`summarise` reports the median and the
5-95 % band of each outcome.

Where the patients come from (all assumptions are stated, none is fitted):

* **Sex** 50/50. **Height** normal per sex, **BMI** log-normal per sex, body mass =
  BMI x height² (the log-normal's median is the reported mean BMI, so its mean is 2-3 % higher): the
  means are the US adult (>= 20 y) NHANES 2015-2018 values of the
  National Center for Health Statistics (Fryar et al., *Anthropometric reference data
  for children and adults: United States, 2015-2018*, Vital Health Stat 3(46), 2021;
  NCHS FastStats "Body measurements"): height 175.4 / 161.7 cm, BMI 29.1 / 29.6 kg/m²
  (men / women), which give mean masses close to the reported 90.6 / 77.5 kg. The
  spreads (height SD 7.6 / 7.1 cm; log-BMI SD 0.20 / 0.24) are read off that report's
  percentile tables and are approximate; heights are cut at +-3 SD, BMI to 16-50.
* **Spasticity**: a Modified Ashworth Scale (MAS) grade per patient. Post-stroke
  spasticity prevalence is reported between 4 % and 43 % (Wissel, Manack & Brainin,
  Neurology 80(3 Suppl 2), 2013); the shares used, 65 % MAS 0 and 15 / 10 / 7 / 3 % for
  MAS 1 / 1+ / 2 / 3 (35 % affected), are an assumption inside that range, as is the map
  from grade to :class:`core.plant.Spasticity` (gain x 0, 0.5, 1, 2, 4 of the default,
  threshold 0.5, 0.4, 0.3, 0.2, 0.1 rad/s). MAS 4 (rigid) is not a passive-exercise case.
* **Model mismatch**: the controllers' nominal model is Winter's estimate from the
  patient's height and mass (as the service does); the true segment masses and
  inertias differ from Winter's population fractions by a log-normal factor per
  segment, SD 10 % (an assumption of the size the segment-parameter literature
  shows between individuals and between tables).

Outcomes per patient and controller: RMS tracking error over all joints [deg];
peak commanded torque [N m]; time during which a joint's commanded torque exceeds
the drive's limit Kg Km i_max (45.6 N m for Table 1's motor) [s]; and, per patient,
whether Table 1's drive could carry the motion at all
(:func:`core.feasibility.check_feasibility` on the same leg with the motors).
A controller the stability check refuses for a patient is not run for that patient
and is counted as refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from core.cluster import DaskRunner, LocalRunner, batch_engine, piece_size, pieces
from core.comparison import CONTROLLER_NAMES
from core.exercises import EXERCISES, exercise
from core.feasibility import check_feasibility
from core.params import MotorParams
from core.plant import Patient, Spasticity
from core.scenarios import scenario
from core.simulate import simulate_batch
from core.stability import check_stability_many
from core.trajectory import Trajectory

#: (height mean [m], height SD [m], BMI median [kg/m²], log-BMI SD) per sex (see the module docstring).
ANTHROPOMETRY_BY_SEX = {"male": (1.754, 0.076, 29.1, 0.20), "female": (1.617, 0.071, 29.6, 0.24)}
#: Modified Ashworth Scale grades, their assumed shares, and the spasticity each stands for.
MAS_GRADES = ("0", "1", "1+", "2", "3")
MAS_SHARES = (0.65, 0.15, 0.10, 0.07, 0.03)
MAS_GAIN_FACTOR = (0.0, 0.5, 1.0, 2.0, 4.0)
MAS_THRESHOLD = (0.5, 0.4, 0.3, 0.2, 0.1)
#: SD of the log of each segment's mass relative to Winter's fraction (individual variation).
SEGMENT_SCALE_SD = 0.10
#: Largest population the API and the CLI run.
MAX_PATIENTS = 5000
#: Memory for one batch's records [bytes]: a batch is cut into chunks below it.
BATCH_MEMORY = 150e6
#: Patients linearised together by the stability check.
CHECK_CHUNK = 64
OUTCOMES = ("rms_error_deg", "peak_torque_nm", "time_over_limit_s")


@dataclass(frozen=True)
class SampledPatient:
    """One drawn patient: sex, the leg the plant has (true segments), MAS grade and its spasticity."""

    sex: str
    patient: Patient
    mas: str
    spasticity: Spasticity

    @property
    def nominal(self) -> Patient:
        """What the controllers believe: Winter's table from the measured height and mass."""
        return Patient(self.patient.body_mass_kg, self.patient.height_m)


def sample_patients(n: int, seed: int = 0) -> list[SampledPatient]:
    """``n`` patients drawn from the distributions of the module docstring (reproducible by ``seed``)."""
    if not (isinstance(n, (int, np.integer)) and 1 <= n <= MAX_PATIENTS):
        raise ValueError(f"n: must be a whole number of patients from 1 to {MAX_PATIENTS}, got {n!r}")
    rng = np.random.default_rng(seed)
    base = Spasticity()
    out = []
    for _ in range(n):
        sex = "male" if rng.random() < 0.5 else "female"
        h_mean, h_sd, bmi_med, bmi_sd = ANTHROPOMETRY_BY_SEX[sex]
        h = float(np.clip(rng.normal(h_mean, h_sd), h_mean - 3 * h_sd, h_mean + 3 * h_sd))
        bmi = float(np.clip(bmi_med * np.exp(rng.normal(0.0, bmi_sd)), 16.0, 50.0))
        s_thigh, s_shank, s_foot = (float(v) for v in np.exp(rng.normal(0.0, SEGMENT_SCALE_SD, 3)))
        scale = (s_thigh, s_shank, s_foot)
        g = int(rng.choice(len(MAS_GRADES), p=MAS_SHARES))
        spas = Spasticity(gain=np.asarray(base.gain) * MAS_GAIN_FACTOR[g], threshold=MAS_THRESHOLD[g])
        out.append(SampledPatient(sex, Patient(bmi * h * h, h, scale), MAS_GRADES[g], spas))
    return out


@dataclass
class PopulationResult:
    """Per-patient outcomes of each controller (NaN where refused or diverged) and the drive's verdict."""

    exercise: str
    seed: int
    patients: list[SampledPatient]
    outcomes: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  #: controller -> outcome -> (n,)
    refused: dict[str, np.ndarray] = field(default_factory=dict)  #: controller -> (n,) bool
    diverged: dict[str, np.ndarray] = field(default_factory=dict)  #: controller -> (n,) bool
    infeasible: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    drive_limit_nm: float = float(MotorParams().torque_limit[0])


@dataclass
class PopulationPiece:
    """Patients ``rows`` of one controller, run as one batch by :func:`population_piece` (here or on a worker)."""

    rows: list[int]
    controllers: list
    plants: list
    reference: Trajectory
    duration: float
    dt: float
    control_rate: float
    q0: np.ndarray
    seed: int
    record_every: int
    torque_limit: float
    engine: str


def population_piece(job: PopulationPiece) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The outcomes (NaN where diverged) and the diverged flags of the patients of ``job``.

    A row that stops early (non-finite) diverged; the stacked records are cut to the shortest
    row, so the others are run again without it (a row does not depend on the others)."""
    n = len(job.rows)
    out = {k: np.full(n, np.nan) for k in OUTCOMES}
    bad = np.zeros(n, dtype=bool)
    live = list(range(n))
    dt_rec = job.record_every * job.dt
    while live:
        batch = simulate_batch(
            [job.controllers[r] for r in live],
            job.reference,
            job.duration,
            plants=[job.plants[r] for r in live],
            dt=job.dt,
            control_rate=job.control_rate,
            q0=job.q0,
            seed=job.seed,
            record_every=job.record_every,
            keep_results=False,
            engine=job.engine,
        )
        full = np.abs(batch.counts) == np.abs(batch.counts).max()
        if not full.all():
            bad[[r for row, r in enumerate(live) if not full[row]]] = True
            live = [r for row, r in enumerate(live) if full[row]]
            continue
        err = batch.error
        for row, r in enumerate(live):
            e, tau = err[row], batch.tau[row]
            if not (np.all(np.isfinite(e)) and np.all(np.isfinite(tau))) or np.abs(e).max() > 2 * np.pi:
                bad[r] = True
                continue
            out["rms_error_deg"][r] = float(np.degrees(np.sqrt(np.mean(e**2))))
            out["peak_torque_nm"][r] = float(np.abs(tau).max())
            out["time_over_limit_s"][r] = float(np.any(np.abs(tau) > job.torque_limit, axis=1).sum() * dt_rec)
        break
    return out, bad


def run_population(
    controllers: Sequence[str],
    n: int,
    exercise_name: str = "hip-rom",
    *,
    seed: int = 0,
    progress: Callable[[int, int, str], None] | None = None,
    runner: LocalRunner | DaskRunner | None = None,
) -> PopulationResult:
    """Every controller on ``n`` sampled patients doing ``exercise_name`` (see the module docstring).

    ``progress(done, total, label)`` is called as work completes (patients checked, simulated).
    ``runner``: where the simulations run (:mod:`core.cluster`; here by default). The drive and
    stability checks run here; the batches, cut into pieces of whole lane groups with one engine
    per group, go to the runner, and the outcomes are the same wherever they ran.
    """
    runner = runner if runner is not None else LocalRunner()
    controllers = list(controllers)
    if (
        not controllers
        or any(c not in CONTROLLER_NAMES for c in controllers)
        or len(set(controllers)) != len(controllers)
    ):
        raise ValueError(
            f"controllers: give one or more of {list(CONTROLLER_NAMES)} without repeats, got {controllers}"
        )
    if exercise_name not in EXERCISES:
        raise ValueError(f"exercise: expected one of {list(EXERCISES)}, got {exercise_name!r}")
    patients = sample_patients(n, seed)
    ex = exercise(exercise_name)
    res = PopulationResult(exercise_name, seed, patients)
    total = n * (1 + 2 * len(controllers))
    done = 0

    def tick(k: int, label: str) -> None:
        nonlocal done
        done += k
        if progress:
            progress(done, total, label)

    scenarios, infeasible = [], np.zeros(n, dtype=bool)
    drive = MotorParams()
    for i, sp in enumerate(patients):
        sc = scenario("patient", sp.nominal)  # nominal model = Winter's estimate
        sc = replace(sc, plant=replace(sc.plant, patient=sp.patient, spasticity=sp.spasticity))
        scenarios.append(sc)
        infeasible[i] = not check_feasibility(replace(sc.plant, motor=drive), ex.reference, ex.duration).feasible
        tick(1, "drive feasibility")
    res.infeasible = infeasible
    limit = res.drive_limit_nm
    # One batch needs plants modelling the same parts: patients without spasticity apart.
    by_parts: dict[tuple, list[int]] = {}
    for i, sc in enumerate(scenarios):
        by_parts.setdefault(tuple(f is None for f in sc.plant.flags()), []).append(i)
    sc0 = scenarios[0]
    assert sc0.control_rate is not None  # the patient scenario samples its control (1 kHz)
    for name in controllers:
        ctrls = [sc.controller(name) for sc in scenarios]
        refused = np.zeros(n, dtype=bool)
        for idx in by_parts.values():
            for chunk in pieces(idx, CHECK_CHUNK):
                reports = check_stability_many(
                    [ctrls[i] for i in chunk],
                    [scenarios[i].plant for i in chunk],
                    dt=sc0.dt,
                    control_rate=sc0.control_rate,
                    reference=ex.reference,
                )
                refused[chunk] = [not r.stable for r in reports]
                tick(len(chunk), f"{name}: stability")
        out = {k: np.full(n, np.nan) for k in OUTCOMES}
        bad = np.zeros(n, dtype=bool)
        groups = {key: [i for i in idx if not refused[i]] for key, idx in by_parts.items()}
        every = max(1, int(round(1.0 / (sc0.control_rate * sc0.dt))))  # every control sample
        n_rec = int(round(ex.duration / sc0.dt)) // every + 2
        size = max(1, int(BATCH_MEMORY // (n_rec * (12 + ctrls[0].theta.size) * 8)))
        jobs = []
        for idx in groups.values():
            if not idx:
                continue
            engine = batch_engine(ctrls[0].kind, len(idx))  # one engine per group, however it is cut
            cut = size if isinstance(runner, LocalRunner) else min(size, piece_size(len(idx), runner.n_workers))
            for chunk in pieces(idx, cut):
                jobs.append(
                    PopulationPiece(
                        list(chunk),
                        [ctrls[i] for i in chunk],
                        [scenarios[i].plant for i in chunk],
                        ex.reference,
                        ex.duration,
                        sc0.dt,
                        sc0.control_rate,
                        ex.q0,
                        seed,
                        every,
                        limit,
                        engine,
                    )
                )

        seen = [0]  # rows simulated so far (the runner reports a running total)

        def progress_of(done_rows: int, total_rows: int, label: str) -> None:
            tick(done_rows - seen[0], label)
            seen[0] = done_rows

        for job, (values, diverged) in zip(
            jobs, runner.map(population_piece, jobs, progress_of, f"{name}: simulation", [len(j.rows) for j in jobs])
        ):
            for k in OUTCOMES:
                out[k][job.rows] = values[k]
            bad[job.rows] = diverged
        tick(int(refused.sum()), f"{name}: simulation")
        res.outcomes[name], res.refused[name], res.diverged[name] = out, refused, bad
    return res


def summarise(res: PopulationResult) -> dict:
    """Median and 5-95 % band of each outcome per controller (over the patients it ran on), the shares
    refused and diverged, and the share of patients Table 1's drive cannot carry."""
    per_controller: dict[str, dict] = {}
    out = {
        "exercise": res.exercise,
        "seed": res.seed,
        "n": len(res.patients),
        "drive_limit_nm": res.drive_limit_nm,
        "infeasible_share": float(res.infeasible.mean()),
        "sexes": {s: sum(p.sex == s for p in res.patients) for s in ANTHROPOMETRY_BY_SEX},
        "body_mass_kg": _band(np.array([p.patient.body_mass_kg for p in res.patients])),
        "height_m": _band(np.array([p.patient.height_m for p in res.patients])),
        "mas": {g: sum(p.mas == g for p in res.patients) for g in MAS_GRADES},
        "controllers": per_controller,
    }
    for name, o in res.outcomes.items():
        per_controller[name] = {
            "refused_share": float(res.refused[name].mean()),
            "diverged_share": float(res.diverged[name].mean()),
            **{k: _band(v) for k, v in o.items()},
        }
    return out


def _band(v: np.ndarray) -> dict:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": None, "p5": None, "p95": None, "n": 0}
    p5, med, p95 = np.percentile(v, [5, 50, 95])
    return {"median": float(med), "p5": float(p5), "p95": float(p95), "n": int(v.size)}
