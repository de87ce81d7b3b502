"""The SQLite session record: background writes, paging, survival across reopen."""

from __future__ import annotations

import threading

from server.history import Event, History


def test_records_are_paged_newest_first_and_filtered(tmp_path):
    history = History(tmp_path / "h.sqlite3")
    history.start()
    for i in range(25):
        history.record(Event(kind="command" if i % 2 else "mode", accepted=i % 3 != 0,
                             client=f"c{i}", message=f"m{i}", request={"i": i},
                             changed=["motion"], previous={"motion": "a"}, new={"motion": "b"}))
    page = history.page(limit=10)
    assert page["total"] == 25
    assert [item["message"] for item in page["items"]] == [f"m{i}" for i in range(24, 14, -1)]
    last = history.page(limit=10, offset=20)
    assert [item["request"]["i"] for item in last["items"]] == [4, 3, 2, 1, 0]
    commands = history.page(limit=100, kind="command")
    assert commands["total"] == 12 and all(i["kind"] == "command" for i in commands["items"])
    refused = history.page(limit=100, accepted=False)
    assert refused["total"] == 9 and all(not i["accepted"] for i in refused["items"])
    item = page["items"][0]
    assert item["changed"] == ["motion"] and item["previous"] == {"motion": "a"}
    history.close()


def test_history_survives_reopening(tmp_path):
    path = tmp_path / "sub" / "h.sqlite3"
    first = History(path)
    first.start()
    first.record(Event(kind="command", accepted=True, client="x", message="before restart"))
    first.close()
    second = History(path)
    second.start()
    second.record(Event(kind="command", accepted=False, client="y", status_code=422, message="after"))
    page = second.page()
    assert [i["message"] for i in page["items"]] == ["after", "before restart"]
    assert page["items"][0]["status_code"] == 422
    second.close()


def test_concurrent_writers_lose_nothing(tmp_path):
    history = History(tmp_path / "h.sqlite3")
    history.start()

    def write(k: int) -> None:
        for i in range(200):
            history.record(Event(kind="command", accepted=True, client=f"t{k}", message=str(i)))

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert history.flush(5.0)
    assert history.page(limit=1)["total"] == 800
    history.close()
    assert history.write_errors == 0
