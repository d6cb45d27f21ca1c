"""What a live session does, and how it reacts: one pure state machine on an injected clock.

:class:`SessionControl` holds a session's mode and decides every reaction:

* every tick it integrates the simulation up to the clock (``LiveSimulation``:
  the compiled loop runs the controller and checks the safety limits at every
  control step, stopping at the trip step), and the
  :class:`core.safety.Supervisor` re-checks every recorded sample;
* a trip that allows it starts a **controlled stop** (hold the current pose,
  clamped into the ROM limits, with relaxed limits, for ``SETTLE_S``); a
  non-finite value, a trip during a controlled stop, a limit broken only by
  the recorded state (the sensors disagree with the leg, so a controlled stop
  would steer by them), the watchdog of a stuck loop and the emergency stop
  **cut the drive**;
* the watchdog (:meth:`SessionControl.watchdog_cut`, called from outside a
  loop that stopped beating) cuts the drive;
* pause holds the leg where the reference was (the exercise clock stops),
  resume continues the plan, stop is a controlled stop, completion holds the
  final pose for ``SETTLE_S``;
* when nobody supervises a supervised session any more
  (:meth:`SessionControl.supervision_lost`) it pauses, holding the leg; only
  a person resumes it;
* in a therapy mode (``core.interaction.LiveInteraction``) a pause and a
  controlled stop hold the per-repetition adaptation, a controlled stop
  hands the leg to the robot (``take_over``) and the therapist may change the
  guidance (:meth:`SessionControl.set_guidance`); the torque sensor's
  interaction-torque limit trips a controlled stop;
* after the drive is cut, :meth:`SessionControl.after_cut` simulates the leg
  on its power-off holding brakes (``core.brakes``) until it is at rest: what
  a real leg does after a cut, recorded like any other samples.

It does no I/O and reads no clock of its own: the clock is injected (seconds
of wall time since the session started) and every event goes to ``emit``.
The session runner (``app.live.runner``) wraps it with threads, the store and
the telemetry; the fault table (``bench/faults.py``) drives the same class on
a virtual clock.

Modes: ``running``, ``paused``, ``stopping`` (a controlled stop is under way),
``halted`` (the drive is cut), ``done``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from app.live.plan import SETTLE_S, SessionPlan
from app.clinic.trip_words import clinical_message
from app.vocabulary import CLINICAL_LABELS, JOINT_LABELS
from core.clinical import CLINICAL_NAMES, JOINTS, joint_to_clinical_deg
from core.interaction import GUIDED_MODES
from core.plant import TorquePulse
from core.safety import EMERGENCY_STOP, SafetyLimits, Supervisor, Trip
from core.trajectory import Hold, TimeShift

#: The event that ends a controlled stop (the robot holds the leg, at rest).
AT_REST = "The leg is at rest and held."

#: Longest simulated stretch integrated in one call [s] (keeps ticks short after a hiccup).
MAX_ADVANCE_S = 0.1
#: The controlled stop's limits are the ROM limits widened by this much [deg] (the leg may coast into them).
STOP_ROM_WIDENING_DEG = 10.0
#: ... and the velocity and torque limits relaxed by this factor.
STOP_RELAX_FACTOR = 2.0
#: After a drive cut the leg is simulated on its brakes for this long [s] (at rest well before).
BRAKE_COAST_S = 1.0

Event = dict[str, Any]


@dataclass
class Record:
    """Samples recorded in one integration call, up to a trip if there was one."""

    t: np.ndarray
    arrays: dict[str, np.ndarray]  #: q, qd, q_ref, qd_ref, tau, error: (n, 3)
    #: a therapy mode's interaction records (``INTERACTION_FIELDS`` of ``core.interaction.InteractionResult``)
    interaction: dict[str, np.ndarray] | None = None


#: What a therapy mode records beyond the passive motion's samples (the summary's work and participation).
INTERACTION_FIELDS = ("tau_patient", "tau_interaction", "tau_sensor", "guidance", "repetition", "fatigue")


class SessionControl:
    """A live session's mode and reactions (see the module docstring)."""

    def __init__(
        self,
        plan: SessionPlan,
        sim: Any,
        supervisor: Supervisor,
        clock: Callable[[], float],
        emit: Callable[[Event], None],
    ) -> None:
        self.plan = plan
        self.sim = sim
        self.supervisor = supervisor
        self.clock = clock
        self.emit = emit
        self.mode = "running"
        self.paused_total = 0.0
        self.pause_start: float | None = None
        self.stop_until: float | None = None
        #: the transition the runner writes when it finishes (None: the API already wrote one)
        self.final_action: str | None = None
        self.final_reason = ""
        self.lag = 0.0
        self.max_lag = 0.0
        self.ticks = 0
        self.cut_t: float | None = None  #: simulated time when the drive was cut
        self.coasted = False

    # ------------------------------------------------------------------ what it reports
    @property
    def traj_time(self) -> float:
        """Exercise time: simulated time minus time spent paused, up to the drive cut (the leg's motion on
        its brakes after it is simulated time, not exercise)."""
        now = self.sim.t if self.cut_t is None else min(self.sim.t, self.cut_t)
        paused = self.paused_total + ((now - self.pause_start) if self.pause_start is not None else 0.0)
        return now - paused

    @property
    def repetitions(self) -> int:
        """Repetitions completed so far."""
        return self.plan.repetitions_done(self.traj_time)

    @property
    def live(self) -> bool:
        """Whether the drive is still on (anything but halted or done)."""
        return self.mode in ("running", "paused", "stopping")

    def _event(
        self,
        kind: str,
        message: str,
        *,
        cause: str | None = None,
        data: dict | None = None,
        t: float | None = None,
        user_id: int | None = None,
    ) -> None:
        self.emit(
            {
                "kind": kind,
                "cause": cause,
                "message": message,
                "t": self.sim.t if t is None else t,
                "data": data,
                "user_id": user_id,
            }
        )

    # ------------------------------------------------------------------ the clock
    def tick(self) -> list[Record]:
        """Integrate up to the clock, check, react; returns what was recorded."""
        if not self.live:
            return []
        now = self.clock()
        lag = now - self.sim.t
        self.lag = lag
        if self.ticks > 2:
            self.max_lag = max(self.max_lag, lag)
        self.ticks += 1
        trip = self.supervisor.watchdog(self.sim.t, lag, 0.0)
        if trip is not None:
            self._trip(trip, cut=False)
            return []
        records: list[Record] = []
        while lag > 0.5 * self.plan.dt * self.sim.granule and self.live:
            step = min(lag, MAX_ADVANCE_S)
            rec = self._record(self.sim.advance(step))
            if rec is not None:
                records.append(rec)
            if self.sim.trip is not None or not self.live or step < MAX_ADVANCE_S:
                break
            lag = self.clock() - self.sim.t
        self._progress()
        return records

    def _record(self, res: Any) -> Record | None:
        if len(res.t) == 0:
            return None
        err = res.q_ref - res.q
        arrays = {"q": res.q, "qd": res.qd, "q_ref": res.q_ref, "qd_ref": res.qd_ref, "tau": res.tau, "error": err}
        kernel_trip = self.sim.trip
        second = self.supervisor.check(res.t, res.q, res.qd, res.tau, err) if self.mode != "stopping" else None
        t = res.t
        if second is not None and kernel_trip is None:
            # the supervisor's own check found what the kernel did not: keep the samples up to the trip
            k = int(np.searchsorted(res.t, second.t, side="right"))
            t = res.t[:k]
            arrays = {key: v[:k] for key, v in arrays.items()}
        inter = (
            {k: np.array(getattr(res, k)[: len(t)]) for k in INTERACTION_FIELDS}
            if hasattr(res, "tau_interaction")
            else None
        )
        rec = Record(np.array(t), {k: np.array(v) for k, v in arrays.items()}, inter)
        if kernel_trip is not None:
            trip = self.supervisor.from_kernel(kernel_trip)
            self.sim.clear_trip()
            self._trip(trip, cut=not self.supervisor.allows_controlled_stop(trip) or self.mode == "stopping")
        elif second is not None:
            # the recorded state broke a limit that the control loop, reading the encoders, did not see: the
            # sensors disagree with the leg, and a controlled stop would steer by them, so cut the drive
            self._trip(second, cut=True)
        return rec

    def _progress(self) -> None:
        if self.mode == "running" and self.traj_time >= self.plan.duration + SETTLE_S:
            self.final_action = self.final_action or "complete"
            self.final_reason = f"completed {self.plan.cycles} repetitions"
            self._event(
                "state",
                f"session completed: {self.plan.cycles} of {self.plan.cycles} repetitions",
                data={"state": "completed"},
            )
            self.mode = "done"
        elif self.mode == "stopping" and self.stop_until is not None and self.sim.t >= self.stop_until:
            self._event("info", AT_REST)
            if self.final_action == "interrupt":
                self._event(
                    "state",
                    f"session interrupted: {self.final_reason}; the leg was brought to rest",
                    data={"state": "interrupted"},
                )
            self.mode = "done"

    # ------------------------------------------------------------------ reactions
    def _controlled_stop(self) -> None:
        """Brake to a hold at the current pose (clamped into the ROM limits), then end after SETTLE_S."""
        self.sim.set_reference(Hold(self.supervisor.hold_pose(self.sim.q)))
        relaxed = self.plan.limits.relaxed(STOP_RELAX_FACTOR)
        widen = np.radians(STOP_ROM_WIDENING_DEG)
        self.sim.set_limits(
            SafetyLimits(
                relaxed.q_min - widen, relaxed.q_max + widen, relaxed.qd_max, relaxed.tau_max, np.full(3, np.inf)
            ).to_kernel()
        )
        if hasattr(self.sim, "take_over"):
            # a therapy mode: the robot takes the leg (full guidance, no load, the adaptation held) and the
            # interaction limit is relaxed like the others (the leg may push while it is brought to rest)
            self.sim.take_over()
            self.sim.set_interaction_limit(self.sim.interaction_limit * STOP_RELAX_FACTOR)
        self.mode = "stopping"
        self.stop_until = self.sim.t + SETTLE_S

    def _words(self, trip: Trip, cut: bool) -> str:
        """The trip in the therapist's words, quoting this session's speed limit (not the trip's threshold)."""
        return clinical_message(trip, drive_cut=cut, speed_limit_deg_s=self.plan.derived.get("speed_limit_deg_s"))

    def _safety_event(self, trip: Trip, *, cut: bool, user_id: int | None = None) -> None:
        data = {**trip.as_event(), "clinical_message": self._words(trip, cut), "drive_cut": cut}
        self._event("safety", trip.message, cause=trip.cause, data=data, t=trip.t, user_id=user_id)

    def _halt(self) -> None:
        self.mode = "halted"
        if self.cut_t is None:
            self.cut_t = self.sim.t

    def _trip(self, trip: Trip, *, cut: bool) -> None:
        first = self.supervisor.tripped is None
        self.supervisor.trip(trip)
        cut = cut or self.mode == "stopping"
        self._safety_event(trip, cut=cut)
        if first and self.final_action is None:
            # the session's end reason is what the therapist reads in the history, the log and the banner: the
            # clinical sentence (the event's message keeps the engineering one, in radians)
            self.final_action = "abort"
            self.final_reason = self._words(trip, cut)
        if cut:
            self._halt()
            self._event(
                "info",
                "The drive was switched off by the emergency stop."
                if trip.cause == EMERGENCY_STOP
                else "The drive was switched off: after this stop the robot could not safely bring the leg "
                "to rest itself. The joint brakes hold the leg.",
            )
            return
        self._event(
            "info", "The robot is bringing the leg to rest and holds it where it is, within this session's range."
        )
        self._controlled_stop()

    # ------------------------------------------------------------------ requests
    def pause(self) -> bool:
        """Hold the leg where the reference is; the exercise clock stops."""
        if self.mode != "running":
            return False
        self.pause_start = self.sim.t
        self.sim.set_reference(Hold(self.plan.trajectory(self.traj_time)[0]))
        if hasattr(self.sim, "set_repetition_start"):
            self.sim.set_repetition_start(np.inf)  # no repetition ends while the leg is held
        self.mode = "paused"
        return True

    def resume(self) -> bool:
        """Continue the plan where it was paused."""
        if self.mode != "paused" or self.pause_start is None:
            return False
        self.paused_total += self.sim.t - self.pause_start
        self.pause_start = None
        self.sim.set_reference(TimeShift(self.plan.trajectory, self.paused_total))
        if hasattr(self.sim, "set_repetition_start"):
            # the per-repetition laws count the plan's repetitions, shifted by the time spent paused
            self.sim.set_repetition_start(self.plan.exercise_start + self.paused_total)
        self.mode = "running"
        return True

    def set_guidance(self, pct: float, user_id: int | None = None) -> bool:
        """The therapist sets the guidance of an assist-as-needed or active-assist session [%] from now on
        (assist-as-needed adapts on from it at the next repetition end)."""
        if self.mode not in ("running", "paused") or not hasattr(self.sim, "set_guidance"):
            return False
        if self.plan.mode not in GUIDED_MODES or not (np.isfinite(pct) and 0.0 <= pct <= 100.0):
            return False
        before = self.sim.guidance * 100.0
        self.sim.set_guidance(pct / 100.0)
        self._event(
            "info",
            f"Guidance set to {pct:.0f} % (was {before:.0f} %)",
            data={"guidance_pct": round(float(pct), 2), "before_pct": round(before, 2)},
            user_id=user_id,
        )
        return True

    def stop(self) -> bool:
        """A controlled stop (the API already wrote the transition)."""
        if self.mode not in ("running", "paused"):
            return False
        self._controlled_stop()
        return True

    def interrupt(self, reason: str) -> bool:
        """A controlled stop that ends the session *interrupted* (the station stops, or the lease is lost)."""
        if not self.live or self.final_action == "interrupt":
            return False
        if self.final_action is None:
            self.final_action, self.final_reason = "interrupt", reason
        self._event("info", f"{reason}: controlled stop")
        if self.mode in ("running", "paused"):
            self._controlled_stop()
        return True

    def emergency_stop(self, reason: str, user_id: int | None = None) -> bool:
        """Cut the drive at once and latch (whatever the mode: a controlled stop under way included)."""
        if not self.live:
            return False
        trip = self.supervisor.emergency_stop(self.sim.t, reason or "operator")
        self._safety_event(trip, cut=True, user_id=user_id)
        self._event(
            "info",
            "Emergency stop: the drive is switched off and the joint brakes hold the leg. The stop "
            "stays latched until it is reset.",
        )
        self._halt()
        return True

    def watchdog_cut(self, trip: Trip) -> None:
        """The loop stopped beating: the watchdog, outside the loop, cuts the drive and aborts the session."""
        self.supervisor.trip(trip)
        self._safety_event(trip, cut=True)
        self._event("info", "The drive was switched off because the robot's control stopped keeping time.", t=trip.t)
        if self.final_action is None:
            self.final_action, self.final_reason = "abort", self._words(trip, True)
        self._halt()

    def supervision_lost(self, silent_s: float) -> bool:
        """No supervising page has been heard for ``silent_s``: pause, holding the leg (only a person
        resumes)."""
        if not self.pause():
            return False
        self._event(
            "state",
            f"Paused: no dashboard supervising this session has been heard from for "
            f"{silent_s:.0f} s. The robot holds the leg. Resume when you are with the patient.",
            cause="supervision_lost",
            data={"state": "paused", "silent_s": round(silent_s, 2)},
        )
        return True

    def after_cut(self) -> Record | None:
        """The leg after the drive was cut, on its holding brakes, until at rest (``BRAKE_COAST_S``): its
        samples (no reference, no commanded torque), once. ``None`` if the drive was not cut."""
        if self.mode != "halted" or self.coasted or self.cut_t is None:
            return None
        self.coasted = True
        res = self.sim.coast(BRAKE_COAST_S, cut_at=self.cut_t)
        none = np.full_like(res.q, np.nan)
        arrays = {"q": res.q, "qd": res.qd, "q_ref": none, "qd_ref": none, "tau": np.zeros_like(res.q), "error": none}
        rest = joint_to_clinical_deg(res.q[-1]) if len(res.t) else joint_to_clinical_deg(self.sim.q)
        pose = ", ".join(f"{CLINICAL_LABELS[n].lower()} {v:.0f}°" for n, v in zip(CLINICAL_NAMES, rest))
        brakes = getattr(self.sim.plant, "brakes", None)
        how = (
            f"the holding brakes engaged {brakes.engage_delay_s * 1000:.0f} ms after the cut"
            if brakes is not None
            else "the robot has no brakes: the leg moved freely"
        )
        self._event(
            "info",
            f"After the drive cut {how}; the leg came to rest at {pose}.",
            data={
                "brakes": brakes is not None,
                "rest_pose_deg": [round(float(v), 2) for v in rest],
                "engaged_at": res.engaged_at,
            },
        )
        return Record(np.array(res.t), arrays) if len(res.t) else None

    def disturb(self, joint: int, magnitude: float, duration: float) -> bool:
        """An external torque pulse on the simulated leg, from now on."""
        if self.mode not in ("running", "paused"):
            return False
        pulse = TorquePulse(joint=int(joint), magnitude=float(magnitude), start=self.sim.t, duration=float(duration))
        self.sim.set_plant(self.sim.plant.with_disturbances(pulse))
        where = JOINT_LABELS[JOINTS[pulse.joint]].lower()
        self._event(
            "info",
            f"Test push on the {where}: {pulse.magnitude:g} N·m for {pulse.duration:g} s",
            data={"joint": pulse.joint, "magnitude_nm": pulse.magnitude, "duration_s": pulse.duration},
        )
        return True
