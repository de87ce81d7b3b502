"""icpg.client against a real server: every call, refusals as ICPGError, the stream, reconnects."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from icpg.client import ICPGClient, ICPGError, ReferenceFrame
from tests.server_support import ServerThread, assert_healthy_but_for_the_host, free_port


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = ServerThread(history_path=tmp_path_factory.mktemp("client") / "h.sqlite3").start()
    yield srv
    srv.stop()


@pytest.fixture()
def client(server):
    with ICPGClient(server.base_url, name="robot-1") as c:
        yield c


def test_every_call(client):
    assert_healthy_but_for_the_host(client.health())
    robot = client.robot()
    motions = client.motions()
    periodic = [m["name"] for m in motions if m["kind"] == "periodic"]
    assert client.command(periodic[0], period=8.5)["new"]["period"] == 8.5
    assert client.command(period=9.5)["new"] == {"motion": periodic[0], "period": 9.5,
                                                 "gamma": client.state()["gamma"], "held": False,
                                                 "station": "moving"}
    assert client.set_mode(0.0)["new"]["gamma"] == 0.0
    assert client.hold()["new"]["held"]
    assert client.resume()["new"]["motion"] == periodic[0]
    started = client.start_program([{"t": 0, "motion": periodic[1]}, {"t": 30, "period": 8}])
    assert started["program"]["state"] == "running"
    assert client.program()["next_index"] == 1
    assert client.cancel_program()["program"]["state"] == "cancelled"
    state = client.state()
    assert len(state["q"]) == robot["n"]
    page = client.history(limit=3)
    assert len(page["items"]) == 3 and page["items"][0]["client"].endswith("(robot-1)")
    assert client.history(limit=5, accepted=True, kind="command")["items"][0]["kind"] == "command"
    csv_text = client.recording_csv(seconds=0.2)
    assert csv_text.startswith("t,phase,motion,period,")


def test_refusals_raise_icpg_error_with_the_details(client):
    with pytest.raises(ICPGError) as err:
        client.command("nope")
    assert err.value.status_code == 422 and "valid motions" in err.value.message
    assert "valid" in err.value.detail
    with pytest.raises(ICPGError) as err:
        client.resume()
    assert err.value.status_code == 409
    with pytest.raises(ICPGError) as err:
        client.set_mode(float("nan"))
    assert err.value.status_code == 422


def test_an_unreachable_server_is_status_0():
    with ICPGClient(f"http://127.0.0.1:{free_port()}", timeout=1.0) as c:
        with pytest.raises(ICPGError) as err:
            c.health()
    assert err.value.status_code == 0


def test_stream_yields_frames_with_gaps(client):
    frames = []
    for frame in client.stream(rate=100):
        frames.append(frame)
        if len(frames) == 30:
            break
    assert all(isinstance(f, ReferenceFrame) for f in frames)
    assert frames[0].gap == 0 and all(f.gap >= 1 for f in frames[1:])
    assert np.median([f.gap for f in frames[1:]]) == pytest.approx(10, abs=2)
    assert frames[-1].q.shape == (7,) and frames[-1].ee.shape == (3,)
    with pytest.raises(ICPGError) as err:
        next(client.stream(rate=0))
    assert err.value.status_code == 422


@pytest.mark.slow
def test_stream_reconnects_after_a_server_restart(tmp_path):
    port = free_port()
    first = ServerThread(port=port, history_path=tmp_path / "h.sqlite3").start()
    frames: list[ReferenceFrame] = []
    done = threading.Event()

    def consume():
        with ICPGClient(f"http://127.0.0.1:{port}") as c:
            for frame in c.stream(rate=50, retry_delay=0.2, max_retries=100):
                frames.append(frame)
                if done.is_set():
                    return

    reader = threading.Thread(target=consume, daemon=True)
    reader.start()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and len(frames) <= 10:   # streaming (a loaded machine
        time.sleep(0.05)                                        # connects later)
    first.stop()
    count_before = len(frames)
    assert count_before > 10
    # the second server plays another motion, so its frames are told from the first's
    second = ServerThread(port=port, history_path=tmp_path / "h.sqlite3",
                          start_moving="vertical_circle").start()
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and len(frames) < count_before + 10:
            time.sleep(0.05)
    finally:
        done.set()
        reader.join(5)
        second.stop()
    assert len(frames) >= count_before + 10
    after = frames[count_before:]
    assert {f.motion for f in frames[:count_before]} == {"horizontal_circle"}
    assert {f.motion for f in after} == {"vertical_circle"}       # every one from the new server
