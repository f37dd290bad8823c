"""The REST API fuzzed from its own OpenAPI document with schemathesis: a real uvicorn
server on 127.0.0.1 over the recording fake session (tests/test_rest.py), every
operation in schemathesis's positive mode (bodies and parameters the schema allows)
and negative mode (ones it forbids, missing or mangled ``Authorization`` headers).

Bounded: ``EXAMPLES`` cases per operation and mode, derandomized (the same cases every
run), a few seconds in all. What must hold:

- no server error (the fake session never fails, so even a 503 would be a bug here);
- every status code, content type and JSON body is the one documented for that route;
- no action reaches the session from a request without the right token: each case is
  checked on the headers actually sent, and each action case is sent again without a
  token and with a wrong one;
- no dangerous action (fault, push, adaptive on) reaches the session as confirmed
  unless the body sent said ``"confirm": true``.

The lockout is raised out of reach here (schemathesis sends many wrong tokens on
purpose); tests/test_http_guard.py tries it.
"""

from __future__ import annotations

import json
from collections import Counter

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from test_rest import TOKEN, FakeSession, _free_port, request

from gcs.server.app import bound_address, create_app, serve, stop
from gcs.server.http_guard import GuardLimits

EXAMPLES = 25
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_headers_conformance, response_schema_conformance, negative_data_rejection]
DANGEROUS = {"inject_fault", "push_plan", "set_adaptive"}
WRONG = "Bearer not-the-operator-token-0123456789"


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    session = FakeSession(tmp_path_factory.mktemp("export"))
    limits = GuardLimits(failures=10**9)  # schemathesis guesses tokens on purpose
    server, thread = serve(create_app(session, TOKEN, limits=limits), port=_free_port())
    host, port = bound_address(server)
    yield session, f"http://{host}:{port}"
    stop(server, thread)


def _sent_body(response) -> object:
    body = response.request.body
    if not body:
        return None
    try:
        return json.loads(body)
    except (ValueError, UnicodeDecodeError):
        return None


def _fuzz(operation, mode: GenerationMode, session: FakeSession, base: str,
          codes: Counter) -> None:
    """``EXAMPLES`` cases of ``operation`` in ``mode``, each checked as the module says."""
    label = f"{operation.method.upper()} {operation.path}"
    action = operation.method.upper() == "POST"

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    def one_case(case):
        before = len(session.action_calls)
        response = case.call(base_url=base, headers={"Authorization": f"Bearer {TOKEN}"})
        codes[(label, mode.value, response.status_code)] += 1
        case.validate_response(response, checks=CHECKS)
        new = session.action_calls[before:]
        sent_auth = response.request.headers.get("Authorization")
        if sent_auth != f"Bearer {TOKEN}":
            assert new == [], f"{label}: {new} without the token ({sent_auth!r})"
        assert len(new) <= 1, f"{label}: one request, {len(new)} actions"
        for call in new:
            if call.method in DANGEROUS and call.kwargs.get("confirm"):
                body = _sent_body(response)
                assert isinstance(body, dict) and body.get("confirm") is True, (
                    f"{label}: {call} confirmed by {response.request.body!r}")
        if action:  # the same request without the token, and with a wrong one
            before = len(session.action_calls)
            for headers in ({}, {"Authorization": WRONG}):  # no token 401, a wrong one 403
                again = case.call(base_url=base, headers=headers)
                assert again.status_code in (401, 403), (label, headers, again.status_code)
            assert session.action_calls[before:] == [], f"{label}: reached unauthorized"

    one_case()


def test_the_api_holds_under_schemathesis(fuzzed):
    session, base = fuzzed
    schema = schemathesis.openapi.from_url(base + "/openapi.json")
    codes: Counter[tuple[str, str, int]] = Counter()
    failures: list[str] = []
    for result in schema.get_all_operations():
        operation = result.ok()
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            try:
                _fuzz(operation, mode, session, base, codes)
            except Unsatisfiable:  # nothing in this operation to make invalid
                pass
            except Exception as exc:  # collected, reported together below
                failures.append(f"{operation.method.upper()} {operation.path} "
                                f"[{mode.value}]: {exc}"[:3000])

    by_code: Counter[int] = Counter()
    for (_, _, code), n in codes.items():
        by_code[code] += n
    examples = sum(by_code.values())
    print(f"\nschemathesis {schemathesis.__version__}: {examples} examples over "
          f"{len({k[0] for k in codes})} operations; status codes {dict(sorted(by_code.items()))}")
    for key in sorted(codes):
        print(f"  {key[0]:<42} {key[1]:<8} {key[2]}: {codes[key]}")
    assert not failures, "\n\n".join(failures)
    assert examples >= 10 * EXAMPLES
    assert {200, 401, 422, 428} <= set(by_code)
    assert not any(code >= 500 for code in by_code)
    # the fuzzing reached the session with confirmed dangerous actions, each checked above
    assert any(c.method in DANGEROUS and c.kwargs.get("confirm") for c in session.action_calls)
    assert request(base, "GET", "/api/health", token=None).status == 200  # still serving
