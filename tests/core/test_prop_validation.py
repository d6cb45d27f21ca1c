"""Property-based tests (hypothesis) of the core's input validation.

Every parameter set and trajectory either accepts a value and stays finite, or
raises ``ValueError`` whose message starts with the name of the offending
field. NaN is never accepted, nor ±inf (except ``duration = inf``, an endless
trajectory).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.params import FrictionParams, LegParams, MotorParams
from core.trajectory import Gait, MinimumJerk, RomCycle, Sine, Step

NONFINITE = st.sampled_from([float("nan"), float("inf"), float("-inf")])
BAD_SCALAR = st.one_of(NONFINITE, st.floats(-1e6, 0.0))  # non-finite or not positive
T = np.linspace(0.0, 5.0, 11)


def bad_vector(draw_from: st.SearchStrategy = BAD_SCALAR) -> st.SearchStrategy:
    """3-vectors with at least one bad entry (others valid), or a wrong shape."""
    good = st.floats(0.01, 10.0)
    return st.one_of(
        st.tuples(st.integers(0, 2), draw_from, good, good).map(
            lambda a: [a[1] if i == a[0] else (a[2] if i < a[0] else a[3]) for i in range(3)]
        ),
        st.lists(good, min_size=0, max_size=5).filter(lambda v: len(v) not in (0, 1, 3)),
        draw_from,
    )


def raises_naming(field: str, make) -> None:
    with pytest.raises(ValueError) as info:
        obj = make()
        if hasattr(obj, "evaluate"):
            obj.evaluate(T)
    assert str(info.value).startswith(f"{field}: "), (field, str(info.value))


@settings(max_examples=150, deadline=None)
@given(field=st.sampled_from(["masses", "lengths", "rotor_inertia", "inertia", "com", "g"]), data=st.data())
def test_leg_params_reject_bad_values_naming_the_field(field: str, data: st.DataObject) -> None:
    if field == "g":
        value = data.draw(st.one_of(NONFINITE, st.floats(-1e6, -1e-9)))
    elif field in ("rotor_inertia", "inertia"):  # zero is allowed there
        value = data.draw(bad_vector(st.one_of(NONFINITE, st.floats(-1e6, -1e-9))))
    elif field == "com":  # must lie on the link: 0 <= a_i <= L_i
        value = data.draw(bad_vector(st.one_of(NONFINITE, st.floats(-1e6, -1e-9), st.floats(0.5, 1e6))))
    else:
        value = data.draw(bad_vector())
    raises_naming(field, lambda: LegParams(**{field: value}))


@settings(max_examples=150, deadline=None)
@given(field=st.sampled_from(["Km", "Ke", "Lm", "Rm", "Im", "Kg", "v_max", "i_max", "current_gain"]), data=st.data())
def test_motor_params_reject_bad_values_naming_the_field(field: str, data: st.DataObject) -> None:
    raises_naming(field, lambda: MotorParams(**{field: data.draw(bad_vector())}))


@settings(max_examples=100, deadline=None)
@given(field=st.sampled_from(["Fs", "Fc", "b", "stribeck_velocity", "smoothing"]), data=st.data())
def test_friction_params_reject_bad_values_naming_the_field(field: str, data: st.DataObject) -> None:
    if field in ("Fc", "b"):  # zero is allowed
        value = data.draw(bad_vector(st.one_of(NONFINITE, st.floats(-1e6, -1e-9))))
    else:
        value = data.draw(bad_vector())
    if field == "Fs":  # must also be >= Fc; a positive Fs below Fc is refused under the same name
        value = data.draw(st.one_of(st.just(value), st.floats(0.0, 0.79)))
    raises_naming(field, lambda: FrictionParams(**{field: value}))


@settings(max_examples=100, deadline=None)
@given(
    masses=st.lists(st.floats(0.01, 50), min_size=3, max_size=3),
    lengths=st.lists(st.floats(0.05, 1.5), min_size=3, max_size=3),
    frac=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
)
def test_valid_leg_params_are_accepted_and_finite(masses: list, lengths: list, frac: list) -> None:
    com = [f * L for f, L in zip(frac, lengths)]
    p = LegParams(masses=masses, lengths=lengths, com=com)
    assert np.all(np.isfinite(p.pack()))


TRAJ_CASES = {
    "Step.target": lambda v: Step(target=v),
    "Step.initial": lambda v: Step(initial=v),
    "Step.t0": lambda v: Step(t0=v),
    "Sine.amplitude": lambda v: Sine(amplitude=v),
    "Sine.omega": lambda v: Sine(omega=v),
    "Sine.offset": lambda v: Sine(offset=v),
    "Sine.phase": lambda v: Sine(phase=v),
    "MinimumJerk.start": lambda v: MinimumJerk(v, [1, 1, 1], 1.0),
    "MinimumJerk.end": lambda v: MinimumJerk([0, 0, 0], v, 1.0),
    "MinimumJerk.duration": lambda v: MinimumJerk([0, 0, 0], [1, 1, 1], v),
    "MinimumJerk.t0": lambda v: MinimumJerk([0, 0, 0], [1, 1, 1], 1.0, t0=v),
    "RomCycle.low": lambda v: RomCycle(v, [1, 1, 1], 2.0, cycles=1),
    "RomCycle.high": lambda v: RomCycle([0, 0, 0], v, 2.0, cycles=1),
    "RomCycle.period": lambda v: RomCycle([0, 0, 0], [1, 1, 1], v, cycles=1),
    "RomCycle.hold": lambda v: RomCycle([0, 0, 0], [1, 1, 1], 2.0, cycles=1, hold=v),
    "RomCycle.lead_in": lambda v: RomCycle([0, 0, 0], [1, 1, 1], 2.0, cycles=1, start=[0.5, 0, 0], lead_in=v),
    "Gait.period": lambda v: Gait(period=v),
    "Gait.scale": lambda v: Gait(scale=v),
}
#: Fields where any finite value is fine: only non-finite ones are bad.
ANY_FINITE = {
    "Step.target",
    "Step.initial",
    "Step.t0",
    "Sine.amplitude",
    "Sine.omega",
    "Sine.offset",
    "Sine.phase",
    "MinimumJerk.start",
    "MinimumJerk.end",
    "MinimumJerk.t0",
    "RomCycle.low",
    "RomCycle.high",
}
VECTOR = {
    "Step.target",
    "Step.initial",
    "Sine.amplitude",
    "Sine.omega",
    "Sine.offset",
    "Sine.phase",
    "MinimumJerk.start",
    "MinimumJerk.end",
    "RomCycle.low",
    "RomCycle.high",
}


@settings(max_examples=300, deadline=None)
@given(case=st.sampled_from(sorted(TRAJ_CASES)), data=st.data())
def test_trajectories_reject_non_finite_and_out_of_range_values(case: str, data: st.DataObject) -> None:
    bad = NONFINITE if case in ANY_FINITE else BAD_SCALAR
    if case == "RomCycle.hold":
        bad = st.one_of(NONFINITE, st.floats(-1e3, -1e-9), st.floats(1.0, 1e3))  # hold must be in [0, period/2)
    if case == "RomCycle.lead_in":
        bad = st.one_of(NONFINITE, st.floats(-1e3, -1e-9))
    if case == "Gait.scale":
        bad = st.one_of(NONFINITE, st.floats(-1e3, 0.0), st.floats(1.0 + 1e-9, 1e3))
    value = data.draw(bad_vector(bad) if case in VECTOR else bad)
    raises_naming(case.split(".")[1], lambda: TRAJ_CASES[case](value))


@settings(max_examples=30, deadline=None)
@given(cls=st.sampled_from([Step, Sine, Gait]), value=st.sampled_from([float("nan"), -1.0, float("-inf")]))
def test_trajectory_duration_is_never_nan_or_negative(cls: type, value: float) -> None:
    raises_naming("duration", lambda: cls(duration=value))
    assert cls(duration=float("inf")).duration == float("inf")  # endless is allowed


@pytest.mark.parametrize("cycles", [1.5, float("inf"), float("nan"), "2", True])
def test_rom_cycle_counts_must_be_whole_numbers(cycles: object) -> None:
    raises_naming("cycles", lambda: RomCycle([0, 0, 0], [1, 1, 1], 2.0, cycles=cycles))
    raises_naming("warmup_cycles", lambda: RomCycle([0, 0, 0], [1, 1, 1], 2.0, cycles=1, warmup_cycles=cycles))
