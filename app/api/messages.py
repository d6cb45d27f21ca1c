"""Validation messages in the words of the people who read them.

A 422's ``detail`` keeps FastAPI's shape: ``loc`` names the field, ``type``
and ``ctx`` carry the machine-readable reason (the limit, the pattern). Only
``msg`` is for people, and :func:`clinical_message` writes it: what is
wrong with *Height*, *Knee flexion to* or *The pause at the flexion end*,
with the unit and the limit, never an internal field name or a regular
expression. A height given in centimetres gets "did you mean … m?".
"""

from __future__ import annotations

import re
from typing import Any

from app.vocabulary import CLINICAL_LABELS

#: field -> (what it is, unit)
FIELDS: dict[str, tuple[str, str]] = {
    "code": ("The patient code", ""),
    "leg_side": ("The treated leg", ""),
    "treated_joint": ("The treated joint", ""),
    "body_mass_kg": ("Body mass", "kg"),
    "height_m": ("Height", "m"),
    "notes": ("The notes", ""),
    "patient_id": ("The patient", ""),
    "exercise_type": ("The exercise", ""),
    "period_s": ("The cycle time", "s"),
    "speed_deg_s": ("The peak speed", "°/s"),
    "speed_percent": ("The speed as a share of the limit", "%"),
    "repetitions": ("The number of repetitions", ""),
    "duration_s": ("The duration", "s"),
    "hold_s": ("The pause at each end", "s"),
    "hold_flexion_s": ("The pause at the flexion end", "s"),
    "hold_extension_s": ("The pause at the extension end", "s"),
    "warmup_cycles": ("The number of warm-up cycles", ""),
    "gait_scale": ("The gait scale", ""),
    "controller": ("The controller", ""),
    "plant": ("The simulated plant", ""),
    "gains": ("The gains", ""),
    "control_rate_hz": ("The control rate", "Hz"),
    "max_speed_deg_s": ("The prescription's speed limit", "°/s"),
    "spec_version": ("The prescription format", ""),
    "prescription_id": ("The prescription", ""),
    "username": ("The user name", ""),
    "password": ("The password", ""),
    "reason": ("The reason", ""),
    "joint": ("The joint", ""),
    "magnitude_nm": ("The torque", "N·m"),
    "name": ("The name", ""),
    "progression_deg": ("The progression per session", "°"),
    "progression_end": ("The end that progresses", ""),
    "therapist": ("The therapist's name", ""),
    "comments": ("The comments", ""),
    "station": ("The station", ""),
    "scenario": ("The scenario", ""),
    "max_points": ("The number of points", ""),
    "mode": ("The therapy mode", ""),
    "guidance_pct": ("The guidance", "%"),
    "resistance_nm": ("The resistance", "N·m"),
    "patient_strength_pct": ("The simulated patient's effort", "%"),
    "patient_fatigue": ("The simulated patient's fatigue", ""),
}
for _j, _label in CLINICAL_LABELS.items():
    FIELDS[f"{_j}_min_deg"] = (f"{_label} from", "°")
    FIELDS[f"{_j}_max_deg"] = (f"{_label} to", "°")
#: What a value of a patterned field may contain (instead of the pattern itself).
PATTERNS = {
    "code": "letters, digits and . _ - only (a pseudonymous code: no spaces, no names)",
    "username": "letters, digits and . _ @ - only",
}
#: A height above this is not in metres.
HEIGHT_CM_ABOVE = 3.0


def field_words(loc: list[Any] | tuple[Any, ...]) -> tuple[str, str, str]:
    """(field name, what it is, unit) of an error location such as ``["body", "height_m"]``."""
    names = [str(x) for x in loc if not isinstance(x, int) and str(x) not in ("body", "query", "path")]
    name = names[-1] if names else ""
    if len(names) > 1 and names[0] == "gains":
        return name, f"The gain {name}", ""
    what, unit = FIELDS.get(name, (None, ""))
    if what is None:
        base = re.sub(r"_(deg_s|deg|s|m|kg|nm|hz|pct)$", "", name).replace("_", " ").strip()
        what = f"The {base}" if base else "This value"
    return name, what, unit


def _num(v: Any) -> str:
    try:
        return f"{float(v):g}"
    except (TypeError, ValueError):
        return str(v)


def clinical_message(err: dict[str, Any]) -> str:
    """A readable ``msg`` for one pydantic error (``type``, ``loc``, ``ctx``, ``input``)."""
    name, what, unit = field_words(err.get("loc") or ())
    typ = str(err.get("type") or "")
    ctx = err.get("ctx") or {}
    given = err.get("input")
    u = f" {unit}" if unit and unit not in ("°", "%") else unit
    if typ in ("greater_than_equal", "greater_than", "less_than_equal", "less_than"):
        key = {"greater_than_equal": "ge", "greater_than": "gt", "less_than_equal": "le", "less_than": "lt"}[typ]
        bound = _num(ctx.get(key))
        if name == "height_m" and key in ("le", "lt") and isinstance(given, (int, float)) and given > HEIGHT_CM_ABOVE:
            return (
                f"Height is given in metres, at most {bound} m: {given:g} looks like centimetres — did you "
                f"mean {given / 100:.2f} m?"
            )
        words = {"ge": "at least", "gt": "more than", "le": "at most", "lt": "less than"}[key]
        return f"{what} must be {words} {bound}{u}"
    if typ == "string_pattern_mismatch":
        return f"{what} may contain {PATTERNS.get(name, 'only letters, digits and simple punctuation')}"
    if typ == "string_too_short":
        return (
            f"{what} is required"
            if ctx.get("min_length", 1) <= 1
            else f"{what} needs at least {ctx.get('min_length')} characters"
        )
    if typ == "string_too_long":
        return f"{what} is too long: at most {ctx.get('max_length')} characters"
    if typ == "missing":
        return f"{what} is required"
    if typ == "extra_forbidden":
        return "This field is not part of the request (a typo?): remove it"
    if typ in ("literal_error", "enum"):
        return f"{what} must be one of {ctx.get('expected', 'the listed choices')}"
    if typ == "datetime_range":
        return f"{what} must lie between {ctx.get('ge')} and {ctx.get('le')} (UTC)"
    if typ == "finite_number":
        return f"{what} must be a finite number"
    if typ in ("float_parsing", "float_type", "int_parsing", "int_type", "int_from_float", "number_type"):
        whole = typ.startswith("int")
        return f"{what} must be a {'whole ' if whole else ''}number{' (e.g. 7.5)' if not whole else ''}"
    if typ in ("too_long", "too_short"):
        return f"{what} has too {'many' if typ == 'too_long' else 'few'} entries"
    if typ in ("dict_type", "list_type", "model_type", "string_type", "bool_type", "bool_parsing"):
        return f"{what} has the wrong kind of value"
    if typ.startswith("json") or not name:
        return "The request could not be read (it is not valid JSON)"
    return f"{what} is not valid"
