"""The history store on both backends (SQLite file, and a database in a throwaway PostgreSQL
cluster): durable records, paging, cleaning and size limits, applied marks, the refusal flood
bound, retention, concurrent writers, stations sharing one database."""

from __future__ import annotations

import json
import math
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import create_engine, func, insert, select

from server.storage import Event, History
from server.storage.events import MAX_CLIENT_CHARS, MAX_JSON_CHARS, MAX_MESSAGE_CHARS
from server.storage.models import EventRow, RefusalWindow
from server.storage.store import REFUSAL_SAMPLES, REFUSAL_WINDOW_S
from tests.pg_support import pg_cluster  # noqa: F401 - the session fixture
from tests.storage_support import Backend, make_backend

ITEM_KEYS = {"id", "ts", "station", "kind", "accepted", "status_code", "client", "message",
             "request", "changed", "previous", "new", "seq", "t"}


@pytest.fixture(params=["sqlite", "postgresql"])
def backend(request, tmp_path):
    cluster = request.getfixturevalue("pg_cluster") if request.param == "postgresql" else None
    b = make_backend(request.param, tmp_path, cluster)
    yield b
    b.close_all()


def _raw_engine(backend: Backend, history: History):
    """A second engine on the same database, for setting up rows a test needs."""
    return create_engine(history._engine.url)


def test_records_are_durable_paged_newest_first_and_filtered(backend):
    history = backend.open()
    ids = []
    for i in range(25):
        ids.append(history.record(Event(
            kind="command" if i % 2 else "mode", accepted=i % 3 != 0, client=f"c{i}",
            message=f"m{i}", request={"i": i}, changed=["motion"], previous={"motion": "a"},
            new={"motion": "b"})))
    assert ids == sorted(ids) and len(set(ids)) == 25
    page = history.page(limit=10)
    assert page["total"] == 25 and page["offset"] == 0 and page["limit"] == 10
    assert [item["message"] for item in page["items"]] == [f"m{i}" for i in range(24, 14, -1)]
    assert [item["id"] for item in page["items"]] == ids[::-1][:10]
    last = history.page(limit=10, offset=20)
    assert [item["request"]["i"] for item in last["items"]] == [4, 3, 2, 1, 0]
    commands = history.page(limit=100, kind="command")
    assert commands["total"] == 12 and all(i["kind"] == "command" for i in commands["items"])
    refused = history.page(limit=100, accepted=False)
    assert refused["total"] == 9 and all(not i["accepted"] for i in refused["items"])
    item = page["items"][0]
    assert set(item) == ITEM_KEYS
    assert item["changed"] == ["motion"] and item["previous"] == {"motion": "a"}
    assert item["station"] == "test-station" and item["seq"] is None and item["t"] is None
    assert history.status() == (True, None)


def test_rows_survive_reopening(backend):
    first = backend.open()
    first.record(Event(kind="command", accepted=True, client="x", message="before restart"))
    first.close()
    second = backend.open()
    second.record(Event(kind="command", accepted=False, client="y", status_code=422, message="after"))
    page = second.page()
    assert [i["message"] for i in page["items"]] == ["after", "before restart"]
    assert page["items"][0]["status_code"] == 422


def test_concurrent_writers_lose_nothing(backend):
    history = backend.open()
    got: list[int] = []
    lock = threading.Lock()

    def write(k: int) -> None:
        for i in range(50):
            row = history.record(Event(kind="command", accepted=True, client=f"t{k}", message=str(i)))
            with lock:
                got.append(row)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(got)) == 200
    assert history.page(limit=1)["total"] == 200


def test_any_string_or_size_is_stored_cleaned_and_cut(backend):
    history = backend.open()
    nasty = "a\ud800b\udfffc\x00d\ud83d\ude00"          # lone surrogates, NUL, a joined pair
    history.record(Event(kind="command\ud800", accepted=False, client=nasty * 100, status_code=422,
                         message=nasty * 1000,
                         request={"motion": nasty, "\udc00key": [nasty, math.nan, math.inf],
                                  "body": "x" * 5_000_000},
                         changed=[nasty] * 10_000, previous={"deep": [[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]},
                         new={"n": math.nan}))
    item = history.page()["items"][0]
    json.dumps(item, ensure_ascii=False, allow_nan=False).encode("utf-8")   # never raises
    assert history.page(kind="command\ud800")["total"] == 1      # a filter is cleaned the same
    assert history.page(kind="\x00\udfff")["total"] == 0
    assert "\x00" not in item["message"] and "\ud800" not in item["message"]
    assert item["message"].startswith("a\ufffdb\ufffdc\ufffdd\U0001F600")
    assert len(item["message"]) <= MAX_MESSAGE_CHARS and len(item["client"]) <= MAX_CLIENT_CHARS
    assert item["kind"] == "command\ufffd"
    assert item["request"]["truncated"] is True and item["request"]["chars"] > 5_000_000
    assert len(json.dumps(item["request"])) <= 2 * MAX_JSON_CHARS
    assert isinstance(item["changed"], list) and item["changed"][-1].endswith("more")
    assert all(isinstance(c, str) for c in item["changed"])
    assert item["new"] == {"n": "nan"}
    assert isinstance(item["previous"], dict)


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(st.characters(codec=None, exclude_categories=()), max_size=40),
       value=st.recursive(st.none() | st.booleans() | st.floats() | st.integers() |
                          st.text(st.characters(exclude_categories=()), max_size=10),
                          lambda inner: st.lists(inner, max_size=4) |
                          st.dictionaries(st.text(st.characters(exclude_categories=()), max_size=5),
                                          inner, max_size=4), max_leaves=12))
def test_property_every_stored_row_pages(backend, text, value):
    history = backend.opened[0] if backend.opened else backend.open()
    history.record(Event(kind=text, accepted=False, client=text, message=text, status_code=422,
                         request=value, changed=[text], previous={text: value}, new={"v": value}))
    page = history.page(limit=1)
    json.dumps(page, ensure_ascii=False, allow_nan=False).encode("utf-8")


def test_mark_applied_sets_seq_and_t(backend):
    history = backend.open()
    row = history.record(Event(kind="command", accepted=True, client="x", message="asked"))
    history.mark_applied(row, 12345, 12.345)
    history.mark_applied(row + 1000, 1, 1.0)          # no such row: nothing happens, no raise
    item = history.page()["items"][0]
    assert item["seq"] == 12345 and item["t"] == pytest.approx(12.345)
    assert item["message"] == "asked"
    history.mark_applied(row, 12346, 12.346, message="applied", new={"motion": "m"},
                         changed=["motion"])
    item = history.page()["items"][0]
    assert (item["seq"], item["message"], item["new"], item["changed"]) == \
        (12346, "applied", {"motion": "m"}, ["motion"])


def test_mark_refused_turns_a_recorded_command_into_a_refusal(backend):
    history = backend.open()
    row = history.record(Event(kind="command", accepted=True, client="x", message="requested"))
    history.mark_refused(row, 503, "not applied: the runtime did not answer \ud800")
    history.mark_refused(row + 1000, 503, "no such row")           # nothing happens, no raise
    item = history.page()["items"][0]
    assert (item["accepted"], item["status_code"], item["message"]) == \
        (False, 503, "not applied: the runtime did not answer \ufffd")
    assert history.page(accepted=True)["total"] == 0


def test_refusal_flood_is_counted_and_sampled_not_stored(backend):
    history = backend.open()
    # a 10-minute flood, time-stamped from the next window on (the store also closes windows
    # by the clock, which would split windows stamped in the past)
    start = (math.floor(time.time() / REFUSAL_WINDOW_S) + 1) * REFUSAL_WINDOW_S
    n = 5000
    for i in range(n):       # 5,000 unauthenticated refusals spread over 10 windows
        history.record_refusal(Event(kind="auth", accepted=False, client=f"10.0.0.{i % 250}",
                                     status_code=401, message="missing or wrong bearer token",
                                     ts=start + i * 10 * REFUSAL_WINDOW_S / n))
    history.record_refusal(Event(kind="auth", accepted=False, client="x", status_code=403,
                                 message="forbidden", ts=start))
    stored = history.page(limit=1000, kind="auth")["total"]
    assert stored == 10 * REFUSAL_SAMPLES + 1
    engine = _raw_engine(backend, history)
    history.close()
    with engine.connect() as conn:
        counts = conn.execute(select(RefusalWindow.status_code, func.sum(RefusalWindow.count),
                                     func.sum(RefusalWindow.sampled), func.count())
                              .group_by(RefusalWindow.status_code)
                              .order_by(RefusalWindow.status_code)).all()
        events = conn.execute(select(func.count()).select_from(EventRow)).scalar_one()
    engine.dispose()
    assert [tuple(r) for r in counts] == [(401, n, 10 * REFUSAL_SAMPLES, 10), (403, 1, 1, 1)]
    assert events == stored                 # 51 rows for 5,001 refusals


def test_retention_by_days_and_rows_keeps_other_stations(backend):
    history = backend.open()
    now = time.time()
    engine = _raw_engine(backend, history)
    with engine.begin() as conn:
        base = {"kind": "command", "accepted": True, "status_code": 200, "client": "c",
                "message": "", "request": "{}", "changed": "[]", "previous": "{}", "new": "{}"}
        conn.execute(insert(EventRow), [
            {**base, "ts": now - 400 * 86400, "station": "test-station", "message": "old mine"},
            {**base, "ts": now - 400 * 86400, "station": "other", "message": "old other"},
            {**base, "ts": now - 10 * 86400, "station": "test-station", "message": "recent"}])
    engine.dispose()
    for i in range(5):
        history.record(Event(kind="command", accepted=True, client="c", message=f"new{i}"))
    history.close()
    pruned = backend.open(history_retention_days=365)
    pruned.prune()                             # (the start-up pass may have done it already)
    mine = [i["message"] for i in pruned.page(limit=100)["items"]]
    assert mine == ["new4", "new3", "new2", "new1", "new0", "recent"]
    everyone = [i["message"] for i in pruned.page(limit=100, all_stations=True)["items"]]
    assert "old other" in everyone and "old mine" not in everyone
    pruned.close()
    capped = backend.open(history_retention_rows=3)
    capped.prune()
    assert [i["message"] for i in capped.page(limit=100)["items"]] == ["new4", "new3", "new2"]
    assert "old other" in [i["message"] for i in capped.page(limit=100, all_stations=True)["items"]]


def test_stations_are_told_apart(backend):
    first = backend.open(station="robot-a")
    first.record(Event(kind="command", accepted=True, client="c", message="from a"))
    if backend.kind == "sqlite":               # one server per file: b follows a on the file
        first.close()
    second = backend.open(station="robot-b")
    second.record(Event(kind="command", accepted=True, client="c", message="from b"))
    assert [i["message"] for i in second.page()["items"]] == ["from b"]
    both = second.page(all_stations=True)["items"]
    assert [(i["station"], i["message"]) for i in both] == [("robot-b", "from b"), ("robot-a", "from a")]
    if backend.kind == "postgresql":           # a clinic: both stations write at once
        assert [i["message"] for i in first.page()["items"]] == ["from a"]
