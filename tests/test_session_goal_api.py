"""A session's goal over REST against a real server (uvicorn in a thread, the real runtime
process): given at the start, cleaned of control characters, changed while the session runs and
after its report is made (PATCH /api/sessions/{id}), refused with a 422 naming `goal` when it is
not a string or too long (nothing changed), on top of the report as text (a goal with markup is
escaped) as it is when the page is served, and in the patient's progress table."""

from __future__ import annotations

import httpx
import pytest

from server.therapy.goal import MAX_GOAL_CHARS
from tests.server_support import ServerThread
from tests.test_therapy_api import wait_report

TOKEN = "session-goal-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("goal") / "h.sqlite3", token=TOKEN,
                       record_seconds=60.0).start()
    try:
        with httpx.Client(base_url=srv.base_url, headers=AUTH, timeout=120.0) as client:
            yield client
    finally:
        srv.stop()


def _patient(api: httpx.Client, code: str) -> int:
    lim = api.get("/api/robot").json()["limits"]
    limits = {"lower": [v + 0.1 for v in lim["lower"]], "upper": [v - 0.1 for v in lim["upper"]],
              "max_velocity": list(lim["max_velocity"])}
    r = api.post("/api/patients", json={"code": code, "limits": limits})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _refused(r: httpx.Response, field: str = "goal") -> str:
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == field and body["detail"].startswith(f"{field}: "), body
    return str(body["detail"])


def test_a_bad_goal_is_a_422_naming_it_and_starts_or_changes_nothing(api):
    pid = _patient(api, "P-goal-bad")
    before = api.get("/api/sessions").json()
    too_long = "x" * (MAX_GOAL_CHARS + 1)
    assert f"at most {MAX_GOAL_CHARS} characters" in _refused(
        api.post("/api/sessions", json={"patient": pid, "goal": too_long}))
    _refused(api.post("/api/sessions", json={"patient": pid, "goal": 5}))
    _refused(api.post("/api/sessions", json={"patient": pid, "goal": ["a"]}))
    _refused(api.post("/api/sessions", json={"patient": pid, "goal": "y" * 5000}))
    assert api.get("/api/sessions").json() == before
    # white space squeezed before the limit: 300 characters once cleaned are a goal
    spaced = "a  " * MAX_GOAL_CHARS
    r = api.post("/api/sessions", json={"patient": pid, "goal": spaced[: 3 * 150]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert r.json()["goal"] == " ".join(["a"] * 150)
    for body in ({}, {"goal": too_long}, {"goal": 1.5}, {"goal": "ok", "state": "ended"}):
        r = api.patch(f"/api/sessions/{sid}", json=body)
        assert r.status_code == 422, (body, r.text)
    _refused(api.patch(f"/api/sessions/{sid}", json={}))
    _refused(api.patch(f"/api/sessions/{sid}", json={"goal": "ok", "state": "x"}), "state")
    assert api.get(f"/api/sessions/{sid}").json()["goal"] == " ".join(["a"] * 150)
    assert api.patch("/api/sessions/999999", json={"goal": "x"}).status_code == 404
    assert api.patch("/api/sessions/0", json={"goal": "x"}).status_code == 422
    with httpx.Client(base_url=str(api.base_url), timeout=30.0) as anon:
        assert anon.patch(f"/api/sessions/{sid}", json={"goal": "x"}).status_code == 401
    refusals = api.get("/api/history", params={"kind": "request", "accepted": "false",
                                               "limit": 50}).json()["items"]
    assert any(e["status_code"] == 422 and e["message"].startswith("goal: ") for e in refusals)
    assert api.post(f"/api/sessions/{sid}/end").status_code == 200
    wait_report(api, sid)
    assert api.delete(f"/api/patients/{pid}").status_code == 200


def test_the_goal_is_kept_changed_and_on_top_of_the_report_as_it_is_when_served(api):
    pid = _patient(api, "P-goal")
    typed = " reach 5 cm\tfurther forward\r\nthan last week\u2028\x7f "
    r = api.post("/api/sessions", json={"patient": pid, "goal": typed})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    goal = "reach 5 cm further forward than last week"
    assert r.json()["goal"] == goal
    assert api.get(f"/api/sessions/{sid}").json()["goal"] == goal
    assert [s["goal"] for s in api.get("/api/sessions", params={"patient": pid}).json()] == [goal]
    # changed while it runs; "" or null: no goal
    r = api.patch(f"/api/sessions/{sid}", json={"goal": ""})
    assert r.status_code == 200 and r.json()["goal"] is None and r.json()["state"] == "running"
    r = api.patch(f"/api/sessions/{sid}", json={"goal": 'lift <script>alert("x")</script> & hold'})
    assert r.status_code == 200, r.text
    assert r.json()["goal"] == 'lift <script>alert("x")</script> & hold'
    assert api.post(f"/api/sessions/{sid}/end").status_code == 200
    assert wait_report(api, sid)["state"] == "reported"
    escaped = 'lift &lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt; &amp; hold'
    for inline in ("true", "false"):
        page = api.get(f"/api/sessions/{sid}/report", params={"inline": inline})
        assert page.status_code == 200
        assert f'<p class="goal"><b>Goal:</b> {escaped}</p>' in page.text.split("<h2", 1)[0]
        assert "<script>alert" not in page.text
    # changed after the report was made: the page served shows the goal as it is now
    r = api.patch(f"/api/sessions/{sid}", json={"goal": "reach the top shelf"})
    assert r.status_code == 200 and r.json()["goal"] == "reach the top shelf"
    assert r.json()["state"] == "reported"
    page = api.get(f"/api/sessions/{sid}/report").text
    assert '<b>Goal:</b> reach the top shelf</p>' in page and "alert" not in page
    progress = api.get(f"/api/patients/{pid}/report", params={"inline": "false"}).text
    assert '<td class="goal">reach the top shelf</td>' in progress
    r = api.patch(f"/api/sessions/{sid}", json={"goal": None})
    assert r.status_code == 200 and r.json()["goal"] is None
    page = api.get(f"/api/sessions/{sid}/report").text
    assert "<b>Goal:</b>" not in page
    # the history says who changed it, without the goal's words
    changes = [e for e in api.get("/api/history", params={"kind": "session", "limit": 50}
                                  ).json()["items"] if e["message"].startswith(f"session {sid}: goal")]
    changes.sort(key=lambda e: e["id"])
    assert [e["message"].rsplit(" ", 1)[1] for e in changes] == ["cleared", "set", "set", "cleared"]
    assert all(e["accepted"] and e["request"] == {"session": sid, "goal": e["message"].endswith("set")}
               for e in changes)
    assert all("shelf" not in e["message"] for e in changes)
    assert api.delete(f"/api/patients/{pid}").status_code == 200
