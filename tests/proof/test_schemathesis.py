"""Hostile input: schemathesis against the service's own OpenAPI description.

Every operation of ``/openapi.json`` gets generated requests, schema-valid
(positive) and schema-invalid (negative), sent authenticated as the
administrator to a real server holding a patient, a prescription, a finished
session with samples and a scheduled one (so small ids hit real rows). Every
response must be a non-5xx that the description allows: a documented status
code, content type, headers and body schema; every schema-invalid request must
be refused with a 4xx. At least 1000 cases in all.

Run with ``make proof`` (``pytest -m proof``); the normal run deselects it.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.checks import not_a_server_error
from schemathesis.generation.modes import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.support.service import Server, hip_rom, login, new_patient, start_server, wait_ended

pytestmark = pytest.mark.proof

CHECKS = [
    negative_data_rejection,
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]
TOTAL_CASES = 2400
COUNTS: Counter = Counter()
STATUS: Counter = Counter()


@pytest.fixture(scope="module")
def proof_srv(tmp_path_factory: pytest.TempPathFactory) -> Any:
    s = start_server(tmp_path_factory.mktemp("proof"))
    c = s.client
    pid = new_patient(c, "PROOF-1")["id"]
    rx = c.post("/api/v1/prescriptions", json=hip_rom(pid, period_s=2.0, repetitions=1, plant="ideal"))
    assert rx.status_code == 201, rx.text
    for _ in range(2):
        r = c.post("/api/v1/sessions", json={"prescription_id": rx.json()["id"]})
        assert r.status_code == 201, r.text
    first = c.get("/api/v1/sessions").json()["items"][-1]["id"]
    assert c.post(f"/api/v1/sessions/{first}/start").status_code == 200
    time.sleep(0.5)
    assert c.post(f"/api/v1/sessions/{first}/stop").status_code == 200
    wait_ended(s, first)
    yield s
    s.stop()


def _operations(s: Server) -> list[Any]:
    schema = schemathesis.openapi.from_url(f"{s.base}/openapi.json")
    ops = [r.ok() for r in schema.get_all_operations()]
    return ops


def test_every_operation_survives_generated_input(proof_srv: Server) -> None:
    s = proof_srv
    ops = _operations(s)
    assert len(ops) >= 30
    per_mode = math.ceil(TOTAL_CASES / (2 * len(ops)))
    failures: list[str] = []
    spare_tokens = [login(s.anon(), "admin", s.password) for _ in range(2 * per_mode + 5)]  # before any failed login
    for op in ops:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            label = f"{op.method.upper()} {op.path} [{mode.value}]"

            @settings(
                max_examples=per_mode,
                deadline=None,
                database=None,
                derandomize=True,
                phases=[Phase.explicit, Phase.generate],
                suppress_health_check=list(HealthCheck),
            )
            @given(case=op.as_strategy(generation_mode=mode))
            def run(case: Any) -> None:
                token = s.token
                if op.path.endswith("/auth/logout"):
                    token = spare_tokens.pop() if spare_tokens else login(s.anon(), "admin", s.password)
                headers = {"Authorization": f"Bearer {token}"}
                COUNTS[label] += 1
                resp = case.call(base_url=s.base, headers=headers, timeout=60)
                STATUS[(label, resp.status_code)] += 1
                case.validate_response(resp, checks=CHECKS, headers=headers)

            try:
                run()
            except Unsatisfiable:  # no parameters and no body: there is no schema-invalid request to make
                assert mode is GenerationMode.NEGATIVE and not COUNTS[label], label
            except (Exception, BaseExceptionGroup) as exc:  # collect every operation's finding, report them together
                failures.append(f"{label}: {exc}"[:3000])
    total = sum(COUNTS.values())
    print(f"\nschemathesis: {len(ops)} operations, {total} cases")
    for (label, code), n in sorted(STATUS.items()):
        print(f"  {label}: {code} x{n}")
    assert not failures, "\n\n".join(failures)
    assert total >= 1000
