"""ICPG_TOKEN: every state-changing call needs `Authorization: Bearer <token>`, and so do the
reads that show callers and their requests (history, recording); other reads do not."""

from __future__ import annotations

import httpx
import pytest

from tests.server_support import ServerThread

TOKEN = "s3cret-token-for-tests"
#: the one origin the module's server lets call it cross-site
CORS_ORIGIN = "http://console.example"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("auth") / "h.sqlite3", token=TOKEN,
                       cors_origins=[CORS_ORIGIN]).start()
    yield srv
    srv.stop()


def periodic_motion(base: str) -> str:
    return next(m["name"] for m in httpx.get(f"{base}/api/motions").json() if m["kind"] == "periodic")


def calls(base: str) -> list[tuple[str, str, dict | None]]:
    name = periodic_motion(base)
    return [("POST", "/api/command", {"motion": name}), ("PUT", "/api/mode", {"gamma": 5}),
            ("POST", "/api/hold", None), ("POST", "/api/resume", None),
            ("POST", "/api/program", {"entries": [{"t": 0, "motion": name}]}),
            ("DELETE", "/api/program", None)]


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"},
                                     {"Authorization": TOKEN}, {"Authorization": f"Basic {TOKEN}"}])
def test_state_changing_calls_without_the_token_are_401(server, headers):
    before = httpx.get(f"{server.base_url}/api/state").json()
    for method, path, body in calls(server.base_url):
        r = httpx.request(method, server.base_url + path, json=body, headers=headers)
        assert r.status_code == 401, (method, path, r.text)
        assert r.headers["www-authenticate"] == "Bearer"
        assert "token" in r.json()["detail"]
    after = httpx.get(f"{server.base_url}/api/state").json()
    assert (after["motion"], after["period"], after["gamma"]) == \
        (before["motion"], before["period"], before["gamma"])


def test_a_malformed_body_without_the_token_is_401_not_422(server):
    r = httpx.post(f"{server.base_url}/api/command", content="{nonsense",
                   headers={"content-type": "application/json"})
    assert r.status_code == 401


def test_with_the_token_calls_go_through(server):
    headers = {"Authorization": f"Bearer {TOKEN}"}
    expected = {"/api/command": 200, "/api/mode": 200, "/api/hold": 200, "/api/resume": 200,
                "/api/program": 200}
    for method, path, body in calls(server.base_url):
        r = httpx.request(method, server.base_url + path, json=body, headers=headers)
        if path == "/api/program" and method == "DELETE":
            assert r.status_code in (200, 409)      # the one-entry program may be done already
        else:
            assert r.status_code == expected[path], (method, path, r.text)


def test_reads_need_no_token_except_the_history_and_the_recording(server):
    for path in ("/api/health", "/api/robot", "/api/motions", "/api/state", "/api/program",
                 "/openapi.json"):
        assert httpx.get(server.base_url + path).status_code == 200, path
    # these show who called from where and what they sent
    for path in ("/api/history", "/api/recording.csv"):
        r = httpx.get(server.base_url + path)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer", path
        assert httpx.get(server.base_url + path, headers={"Authorization": f"Bearer {TOKEN}"},
                         timeout=60.0).status_code == 200, path     # the whole window as CSV


def test_refusals_are_recorded(server):
    httpx.post(f"{server.base_url}/api/hold", headers={"Authorization": "Bearer nope"})
    # unauthenticated refusals are sampled (the first few of each window get a row)
    items = httpx.get(f"{server.base_url}/api/history", params={"kind": "auth", "limit": 100},
                      headers={"Authorization": f"Bearer {TOKEN}"}).json()["items"]
    assert items and all(not i["accepted"] and i["status_code"] == 401 for i in items)
    assert all(set(i["request"]) == {"method", "path"} for i in items)
    assert TOKEN not in str(items)


@pytest.mark.slow
def test_a_non_ascii_token_works(tmp_path):
    token = "s\u00e9same-\u00fcber-\u2603"
    srv = ServerThread(history_path=tmp_path / "h.sqlite3", token=token).start()
    try:
        good = httpx.post(f"{srv.base_url}/api/hold",
                          headers={"Authorization": b"Bearer " + token.encode("utf-8")})
        bad = httpx.post(f"{srv.base_url}/api/hold", headers={"Authorization": b"Bearer s\xc3\xa9same"})
    finally:
        srv.stop()
    assert good.status_code == 200 and bad.status_code == 401


def test_the_python_client_sends_the_token(server):
    from icpg.client import ICPGClient, ICPGError

    with ICPGClient(server.base_url, token=TOKEN) as good, ICPGClient(server.base_url) as anon:
        assert good.set_mode(3.0)["new"]["gamma"] == 3.0
        with pytest.raises(ICPGError) as err:
            anon.set_mode(4.0)
        assert err.value.status_code == 401
        assert anon.state()["gamma"] == 3.0


def test_cors_allows_only_the_configured_origins(server):
    preflight = {"Access-Control-Request-Method": "POST"}
    ok = httpx.options(f"{server.base_url}/api/command", headers={"Origin": CORS_ORIGIN, **preflight})
    other = httpx.options(f"{server.base_url}/api/command",
                          headers={"Origin": "http://evil.example", **preflight})
    assert ok.headers.get("access-control-allow-origin") == CORS_ORIGIN
    assert "access-control-allow-origin" not in other.headers


def test_the_openapi_declares_the_token_on_exactly_the_routes_that_refuse_without_it(server):
    """The bearer scheme in /openapi.json is the truth: every operation that declares it answers
    401 to an anonymous call (the body is never looked at first), every other answers something
    else. Path parameters get 1, bodies nothing."""
    schema = httpx.get(f"{server.base_url}/openapi.json").json()
    assert schema["components"]["securitySchemes"]["token"] == {
        "type": "http", "scheme": "bearer", "description": schema["components"][
            "securitySchemes"]["token"]["description"]}
    declared, refused = set(), set()
    for path, operations in schema["paths"].items():
        for method, operation in operations.items():
            if operation.get("security") == [{"token": []}]:
                declared.add((method, path))
            url = server.base_url + path.replace("{patient_id}", "1").replace(
                "{session_id}", "1").replace("{name}", "trend.png")
            if httpx.request(method.upper(), url, timeout=30).status_code == 401:
                refused.add((method, path))
    assert declared == refused, (sorted(declared - refused), sorted(refused - declared))
    assert ("post", "/api/command") in declared and ("get", "/api/state") not in declared
