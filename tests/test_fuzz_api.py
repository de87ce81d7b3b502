"""Property-based fuzzing of every REST operation from the service's own OpenAPI schema
(schemathesis + hypothesis) against a real server: no 5xx, responses match the schema, and the
reference never leaves the joint limits whatever the calls did. Then raw fuzzing: random byte
strings and random JSON (lone surrogates, NUL, odd types) with random content types and Origins
posted to every endpoint: never a 5xx, and the history still pages."""

from __future__ import annotations

import json
import sqlite3

import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import response_schema_conformance, status_code_conformance

from tests.server_support import REPO, ServerThread


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("fuzz") / "h.sqlite3",
                       record_seconds=5.0).start()
    yield srv
    srv.stop()


#: the REST contract as committed (scripts/openapi_snapshot.py); a test below checks that the live
#: service serves exactly it, so loading it here costs the collection no app build
SNAPSHOT = json.loads((REPO / "docs" / "openapi.json").read_text(encoding="utf-8"))
schema = schemathesis.openapi.from_dict(SNAPSHOT)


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


def test_the_live_server_serves_the_fuzzed_schema(http):
    assert http.get("/openapi.json").json() == SNAPSHOT, \
        "docs/openapi.json is not the served schema: run scripts/openapi_snapshot.py --write"


def test_the_fuzzed_endpoints_are_every_endpoint_the_service_serves():
    served = {(method.upper(), path) for path, ops in SNAPSHOT["paths"].items() for method in ops}
    assert set(ENDPOINTS) - UNKNOWN == served


@schema.parametrize()
@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.function_scoped_fixture])
def test_every_operation_from_the_schema(case, fuzz_server, http, limits):
    case.call_and_validate(base_url=fuzz_server.base_url,
                           checks=[not_a_server_error, response_schema_conformance,
                                   status_code_conformance])
    assert_inside_limits(http, limits)


def test_after_the_fuzzing_the_loop_is_alive_and_inside_the_limits(http, limits):
    assert http.get("/api/health").json()["loop_alive"]
    assert_inside_limits(http, limits)


# ------------------------------------------------------------------ raw bytes and random JSON

#: a path and a method the service does not serve
UNKNOWN = {("POST", "/api/nothing"), ("PATCH", "/api/command")}
#: every path and method the service serves (a test checks this against its schema), plus UNKNOWN
ENDPOINTS = sorted({
    ("DELETE", "/api/patients/{patient_id}"), ("DELETE", "/api/program"), ("GET", "/api/health"),
    ("GET", "/api/history"), ("GET", "/api/motions"), ("GET", "/api/patients"),
    ("GET", "/api/patients/{patient_id}"), ("GET", "/api/patients/{patient_id}/exercises"),
    ("GET", "/api/patients/{patient_id}/figures/{name}"), ("GET", "/api/patients/{patient_id}/report"),
    ("GET", "/api/program"), ("GET", "/api/recording.csv"), ("GET", "/api/robot"),
    ("GET", "/api/sessions"), ("GET", "/api/sessions/{session_id}"),
    ("PATCH", "/api/sessions/{session_id}"),
    ("GET", "/api/sessions/{session_id}/figures/{name}"),
    ("GET", "/api/sessions/{session_id}/recording.csv"),
    ("GET", "/api/sessions/{session_id}/recording.csv.gz"), ("GET", "/api/sessions/{session_id}/report"),
    ("GET", "/api/state"), ("POST", "/api/command"), ("POST", "/api/exercises"),
    ("POST", "/api/exercises/preview"), ("POST", "/api/hold"), ("POST", "/api/patients"),
    ("POST", "/api/program"), ("POST", "/api/resume"), ("POST", "/api/sessions"),
    ("POST", "/api/sessions/{session_id}/end"), ("POST", "/api/sessions/{session_id}/sets"),
    ("PUT", "/api/mode"), ("PUT", "/api/patients/{patient_id}")} | UNKNOWN)

_chars = st.one_of(st.characters(), st.characters(categories=["Cs"]), st.sampled_from("\x00\"\\"))
# (st.text would drop the lone surrogates: a list of characters joined keeps them)
_text = st.lists(_chars, max_size=30).map("".join)
_keys = st.one_of(st.sampled_from(["motion", "period", "gamma", "entries", "t"]), _text)
_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), _text,
                     st.sampled_from(["horizontal_circle", "centre", ""]))
_json = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(_keys, inner, max_size=4)), max_leaves=12)


def _encode(value: object) -> bytes:
    """JSON text as a careless or hostile client may send it: NaN allowed, lone surrogates
    either escaped (\\udXXX) or raw (not UTF-8)."""
    text = json.dumps(value, ensure_ascii=True)
    return text.encode("utf-8", "surrogatepass")


#: motion names: half odd text (lone surrogates, NUL, quotes), half real names
_names = st.one_of(_text, st.sampled_from(["horizontal_circle", "centre", ""]))
_entry = st.fixed_dictionaries({}, optional={"t": _scalars, "motion": _names, "period": _scalars})
#: bodies shaped like the API's own, with odd values: the likeliest to get past the parser
_api_shaped = st.fixed_dictionaries({}, optional={
    "motion": _names, "period": _scalars, "gamma": _scalars,
    "entries": st.one_of(st.lists(_entry, max_size=3), _scalars)})
_bodies = st.one_of(st.binary(max_size=600), _json.map(_encode), _api_shaped.map(_encode),
                    _api_shaped.map(lambda v: json.dumps(v, ensure_ascii=False).encode("utf-8", "surrogatepass")))
_json_type = "application/json"
_content_types = st.one_of(st.just(_json_type), st.sampled_from([
    None, "application/json; charset=utf-8", "text/plain", "application/x-www-form-urlencoded",
    "multipart/form-data; boundary=x", "application/merge-patch+json",
    "application/json; charset=utf-16", "*/*", ""]))
_origins = st.one_of(st.none(), st.sampled_from(["same", "http://evil.example", "null", ""]))


def _post_random(server, endpoint: tuple[str, str], body: bytes, content_type: str | None,
                 origin: str | None) -> None:
    method, path = endpoint
    headers = {}
    if content_type is not None:
        headers["content-type"] = content_type
    if origin is not None:
        headers["origin"] = server.base_url if origin == "same" else origin
    path = path.replace("{", "").replace("}", "")
    r = httpx.request(method, server.base_url + path, content=body, headers=headers, timeout=10.0)
    assert r.status_code < 500, (method, path, body[:200], headers, r.status_code, r.text[:300])
    if r.headers.get("content-type", "").startswith("application/json"):
        r.json()


_WRITES = [e for e in ENDPOINTS if e[0] != "GET"]
_READS = [e for e in ENDPOINTS if e[0] == "GET"]


@pytest.mark.parametrize("endpoint", _WRITES, ids=[f"{m} {p}" for m, p in _WRITES])
@given(body=_bodies, content_type=_content_types, origin=_origins)
@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
def test_random_bytes_and_json_to_every_state_changing_endpoint_are_never_a_5xx(
        fuzz_server, endpoint, body, content_type, origin):
    _post_random(fuzz_server, endpoint, body, content_type, origin)


@given(body=_bodies, content_type=_content_types, origin=_origins)
@settings(suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
def test_random_bytes_and_json_to_every_read_are_never_a_5xx(fuzz_server, body, content_type,
                                                             origin):
    # each drawn request goes to every read: the reads are cheap, and one test keeps the
    # number of draws the profile's
    for endpoint in _READS:
        _post_random(fuzz_server, endpoint, body, content_type, origin)


def test_after_the_raw_fuzzing_the_history_pages_and_the_database_is_sound(http, fuzz_server):
    total, offset = None, 0
    while total is None or offset < min(total, 5000):
        r = http.get("/api/history", params={"limit": 500, "offset": offset})
        assert r.status_code == 200, r.text[:300]
        total = r.json()["total"]
        json.dumps(r.json()).encode("utf-8")
        offset += 500
    assert total > 0
    with sqlite3.connect(f"file:{fuzz_server.settings.history_path}?mode=ro", uri=True) as db:
        assert db.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
