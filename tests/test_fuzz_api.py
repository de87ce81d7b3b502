"""Property-based fuzzing of every REST operation from the service's own OpenAPI schema
(schemathesis + hypothesis) against a real server: no 5xx, responses match the schema, and the
reference never leaves the joint limits whatever the calls did."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import response_schema_conformance, status_code_conformance

from tests.server_support import ServerThread


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("fuzz") / "h.sqlite3",
                       record_seconds=5.0).start()
    yield srv
    srv.stop()


def _load_schema() -> schemathesis.BaseSchema:
    """The OpenAPI document the service serves at /openapi.json, built from the same app
    (schemathesis needs it at collection time, before any server runs)."""
    from server.app import create_app
    from server.config import Settings
    from server.controller import Controller

    controller = Controller(Settings(console=False, history_path=":memory:" ))
    try:
        return schemathesis.openapi.from_dict(create_app(controller).openapi())
    finally:
        controller.stop()


schema = _load_schema()


@pytest.fixture(scope="module")
def http(fuzz_server):
    with httpx.Client(base_url=fuzz_server.base_url, timeout=10.0) as client:
        yield client


@pytest.fixture(scope="module")
def limits(http):
    return http.get("/api/robot").json()["limits"]


def assert_inside_limits(http: httpx.Client, lim: dict) -> None:
    state = http.get("/api/state").json()
    q, dq = np.array(state["q"]), np.array(state["dq"])
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
    assert np.all(q > lim["lower"]) and np.all(q < lim["upper"]), state
    assert np.all(np.abs(dq) < lim["max_velocity"]), state


@schema.parametrize()
@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.function_scoped_fixture])
def test_every_operation_from_the_schema(case, fuzz_server, http, limits):
    case.call_and_validate(base_url=fuzz_server.base_url,
                           checks=[not_a_server_error, response_schema_conformance,
                                   status_code_conformance])
    assert_inside_limits(http, limits)


def test_the_live_server_serves_the_fuzzed_schema(http):
    assert http.get("/openapi.json").json() == schema.raw_schema


def test_after_the_fuzzing_the_loop_is_alive_and_inside_the_limits(http, limits):
    assert http.get("/api/health").json()["loop_alive"]
    assert_inside_limits(http, limits)
