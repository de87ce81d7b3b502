"""The session recording's file: compact numbers that the report's reader reads back within the
stated precision (never a denormal, a missing value an empty cell), rows formatted by the
schema (columns appended to it included), the live ring read a block at a time, the time base
(t from the session's start, kept when a session continues after a crash), and the files'
streamed pieces (whole lines only, gzip)."""

from __future__ import annotations

import gzip
import json
import re
from pathlib import Path

import numpy as np
import pytest

from cpg import schema
from server.runtime.reader import SharedRecording
from server.runtime.recording_format import TINY, RowFormat, column_formats
from server.therapy.downloads import complete_size, file_chunks, gzip_chunks
from server.therapy.recorder import TIME_BASE_FILE, SessionRecorder, TimeBase, cut_torn_line
from server.therapy.report.recording import parse_recording, read_recording

JOINTS = [f"lbr_iiwa_joint_{k + 1}" for k in range(7)]
NAMES = ["horizontal_circle", "banana", "nan"]          # names holding "nan" stay as they are
WIDTH = len(schema.header(schema.RECORDING, JOINTS))


def sample_rows(n: int, t_start: float = 1075.5, seed: int = 0) -> np.ndarray:
    """(n, WIDTH) rows as the ring holds them: t at 100 Hz from `t_start`, phase, a motion code
    (runs of each name, and holds), a period (NaN while held), values of every magnitude."""
    rng = np.random.default_rng(seed)
    rows = rng.normal(scale=1.5, size=(n, WIDTH))
    rows[:, 0] = t_start + 0.01 * np.arange(n)
    rows[:, 1] = rng.uniform(0, 1e4, n)
    rows[:, 2] = np.repeat(np.arange(n) // max(1, n // 7) % 4 - 1, 1)[:n]   # -1: hold
    rows[:, 3] = np.where(rows[:, 2] < 0, np.nan, 8.0)
    rows[:, 4:] *= 10.0 ** rng.integers(-9, 2, size=(n, WIDTH - 4))      # 1e-9 .. 10
    rows[::5, 10] = -8.4e-323                                           # denormals
    rows[::7, 11] = 3e-13                                               # tiny
    rows[::3, 12] = -0.0
    rows[: n // 3, -18:-4] = np.nan                                     # a joint not measured
    return rows


def fake_recording(rate: float = 100.0) -> tuple[SharedRecording, list[np.ndarray]]:
    """A real `SharedRecording` over a ring that hands out the rows queued in the list."""
    queue: list[np.ndarray] = []

    class Ring:
        def recording_since(self, count: int) -> tuple[np.ndarray, int, int]:
            rows = np.concatenate(queue) if queue else np.empty((0, WIDTH))
            queue.clear()
            return rows, count + len(rows), 0

    return SharedRecording(Ring(), JOINTS, NAMES, rate), queue  # type: ignore[arg-type]


def name_of(code: float) -> str:
    return "hold" if code < 0 else NAMES[int(code)]


# ---------------------------------------------------------------- the numbers
def test_compact_rows_read_back_by_the_report_within_the_stated_precision() -> None:
    rows = sample_rows(3000)
    text = ",".join(schema.header(schema.RECORDING, JOINTS)) + "\n" + \
        RowFormat(schema.RECORDING, len(JOINTS)).lines(rows, name_of, t0=1075.5)
    rec = parse_recording(text)
    assert rec.joint_names == tuple(JOINTS) and len(rec) == len(rows)
    np.testing.assert_allclose(rec.t, rows[:, 0] - 1075.5, rtol=0, atol=1e-9)
    assert rec.t[0] == 0.0
    np.testing.assert_allclose(rec.phase, rows[:, 1], rtol=5e-10, atol=0)
    assert list(rec.motion) == [name_of(c) for c in rows[:, 2]]
    np.testing.assert_array_equal(np.isnan(rec.period), np.isnan(rows[:, 3]))
    # every joint vector and point: at most 5e-7 of the value off (%.7g), a tiny one 0
    for f in schema.RECORDING:
        if not f.is_array:
            continue
        cols = [k for k, name in enumerate(schema.header(schema.RECORDING, JOINTS))
                if name in f.columns(JOINTS)]
        want, got = rows[:, cols], getattr(rec, f.name)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        ok = np.isfinite(want)
        want = np.where(np.abs(want) < TINY, 0.0, want)
        assert np.all(np.abs(got[ok] - want[ok]) <= 5e-7 * np.abs(want[ok])), f.name
    # positions below 10 rad / 10 m: off by at most 0.5e-6 (rad, m)
    small = np.abs(rows[:, 4:11]) < 10
    assert np.all(np.abs(rec.q - rows[:, 4:11])[small] <= 5e-7 + 1e-15)


def test_no_denormal_no_negative_zero_no_nan_and_half_the_bytes_of_repr() -> None:
    rows = sample_rows(2000)
    text = RowFormat(schema.RECORDING, len(JOINTS)).lines(rows, name_of)
    assert not re.search(r"e-3\d\d", text) and not re.search(r"e-(1[3-9]|[2-9]\d)", text)
    assert ",-0," not in text and ",-0\n" not in text
    assert "nan" not in text.replace(",banana,", ",").replace(",nan,", ",")
    cells = [line.split(",") for line in text.splitlines()]
    assert {len(c) for c in cells} == {WIDTH}
    held = [c for c in cells if c[2] == "hold"]
    assert held and all(c[3] == "" for c in held)               # a posture's period: empty
    assert {c[2] for c in cells} == {"hold", *NAMES}
    old = "".join(",".join(map(repr, r.tolist())) + "\n" for r in rows)
    assert len(text) < 0.75 * len(old)


def test_the_row_format_follows_the_schema_with_columns_appended() -> None:
    extra = (*schema.RECORDING, schema.Field("flag", "scalar"), schema.Field("count", "scalar"))
    formats = column_formats(extra, 3)
    assert len(formats) == len(schema.header(extra, ["a", "b", "c"]))
    assert formats[2] == "" and formats[-2:] == ["%.10g", "%.10g"]
    rows = np.zeros((4, len(formats)))
    rows[:, 0] = [10.0, 10.01, 10.02, 10.03]
    rows[:, -1] = [0, 1, 12, 1234567]
    lines = RowFormat(extra, 3).lines(rows, lambda c: "hold", t0=10.0).splitlines()
    assert [line.split(",")[-1] for line in lines] == ["0", "1", "12", "1234567"]
    assert [line.split(",")[0] for line in lines] == ["0", "0.01", "0.02", "0.03"]
    with pytest.raises(ValueError, match="columns expected"):
        RowFormat(extra, 3).lines(rows[:, :-1], lambda c: "hold")


def test_the_live_ring_is_read_a_block_at_a_time(tmp_path: Path) -> None:
    from server.config import Settings
    from tests.runtime_support import InProcessRuntime

    rt = InProcessRuntime(Settings(console=False, simulate=True, record_seconds=3.0,
                                   history_path=tmp_path / "h.sqlite3"))
    try:
        rt.tick(1, 4500)                              # 4.5 s: the ring (3 s) wrapped
        recording = SharedRecording(rt.shared, JOINTS, rt.names, 100.0)
        whole = recording.snapshot()
        blocks = list(recording.blocks(block_rows=64))
        assert max(len(b) for b in blocks) <= 64
        np.testing.assert_array_equal(np.concatenate(blocks), whole)
        np.testing.assert_array_equal(np.concatenate(list(recording.blocks(1.0, 50))),
                                      recording.snapshot(1.0))
        text = recording.to_csv()
        assert text == "".join(recording.iter_csv())
        assert text.startswith(recording.header_line()) and text.count("\n") == len(whole) + 1
        assert float(text.splitlines()[1].split(",")[0]) == pytest.approx(whole[0, 0])  # CPG t
    finally:
        rt.close()


# ---------------------------------------------------------------- the time base
def test_a_session_file_starts_at_0_and_says_its_cpg_offset(tmp_path: Path) -> None:
    recording, queue = fake_recording()
    path = tmp_path / "session-1" / "recording.csv"
    recorder = SessionRecorder(recording, path, 0, 60.0)
    rows = sample_rows(500, t_start=1075.5)
    queue.append(rows[:200])
    recorder.drain()
    queue.append(rows[200:])
    recorder.stop()
    rec = read_recording(path)
    assert len(rec) == 500 and recorder.rows == 500
    assert rec.t[0] == 0.0 and rec.t[-1] == pytest.approx(4.99, abs=1e-9)
    base = TimeBase.read(path)
    assert base is not None and [(p.first_row, p.cpg_offset_s) for p in base.parts] == [(0, 1075.5)]
    np.testing.assert_allclose(base.cpg_times(rec.t), rows[:, 0], atol=1e-9)
    assert json.loads((path.parent / TIME_BASE_FILE).read_text())["parts"][0]["cpg_offset_s"] == 1075.5
    (path.parent / TIME_BASE_FILE).write_text('{"parts": [{"first_row": "x"}]}')
    assert TimeBase.read(path) is None                  # unreadable: taken as none, logged


def test_a_continued_session_keeps_one_time_base(tmp_path: Path) -> None:
    path = tmp_path / "session-2" / "recording.csv"
    recording, queue = fake_recording()
    first = SessionRecorder(recording, path, 0, 60.0)
    queue.append(sample_rows(300, t_start=500.0))
    first.stop()
    with open(path, "a") as fh:                       # the crash tore the line being written
        fh.write("3.01,12.5,horizontal_ci")
    # the new runtime's clock goes on from the old one's (its recovery point): the same offset
    recording, queue = fake_recording()
    again = SessionRecorder(recording, path, 0, 60.0, append=True)
    assert again.rows == 300
    queue.append(sample_rows(100, t_start=510.0, seed=1))
    again.stop()
    # then a runtime whose clock starts lower: a new part, one sample after the last t
    recording, queue = fake_recording()
    third = SessionRecorder(recording, path, 0, 60.0, append=True)
    queue.append(sample_rows(100, t_start=2.0, seed=2))
    third.stop()
    rec = read_recording(path)
    assert len(rec) == 500 and third.rows == 500
    assert np.all(np.diff(rec.t) > 0), "the recording's time went back"
    assert rec.t[300] == pytest.approx(10.0) and rec.t[400] == pytest.approx(rec.t[399] + 0.01)
    base = TimeBase.read(path)
    assert base is not None and [p.first_row for p in base.parts] == [0, 400]
    cpg = base.cpg_times(rec.t)
    np.testing.assert_allclose(cpg[[0, 300, 400, 499]], [500.0, 510.0, 2.0, 2.99], atol=1e-6)


def test_a_file_whose_header_was_torn_gets_its_header_again(tmp_path: Path) -> None:
    path = tmp_path / "recording.csv"
    path.write_text("t,phase,mot")
    recording, queue = fake_recording()
    recorder = SessionRecorder(recording, path, 0, 60.0, append=True)
    queue.append(sample_rows(20))
    recorder.stop()
    rec = read_recording(path)
    assert len(rec) == 20 and rec.t[0] == 0.0


def test_an_older_file_in_cpg_time_is_continued_in_cpg_time(tmp_path: Path) -> None:
    path = tmp_path / "recording.csv"
    rows = sample_rows(50, t_start=900.0).tolist()
    path.write_text(",".join(schema.header(schema.RECORDING, JOINTS)) + "\n"
                    + "".join(f"{r[0]!r},{r[1]!r},hold,,{','.join(map(repr, r[4:]))}\n"
                              for r in rows))
    assert cut_torn_line(path) == pytest.approx(900.49)
    recording, queue = fake_recording()
    recorder = SessionRecorder(recording, path, 0, 60.0, append=True)
    queue.append(sample_rows(10, t_start=901.0))
    recorder.stop()
    rec = read_recording(path)
    assert len(rec) == 60 and rec.t[0] == 900.0 and rec.t[50] == pytest.approx(901.0)
    assert [(p.first_row, p.cpg_offset_s) for p in TimeBase.read(path).parts] == [(0, 0.0)]


# ---------------------------------------------------------------- the pieces of a download
def test_a_download_sends_whole_lines_in_pieces_plain_or_gzip(tmp_path: Path) -> None:
    path = tmp_path / "recording.csv"
    body = b"".join(b"%d,%s\n" % (k, b"x" * (k % 97)) for k in range(40000))
    path.write_bytes(body + b"12,torn")
    size = complete_size(path, path.stat().st_size)
    assert size == len(body)
    assert complete_size(path, 5) == body.index(b"\n", 0) + 1 and complete_size(path, 1) == 0
    pieces = list(file_chunks(path, size, chunk=1 << 16))
    assert max(map(len, pieces)) == 1 << 16 and b"".join(pieces) == body
    packed = list(gzip_chunks(path, size, chunk=1 << 16))
    assert len(packed) > 2 and gzip.decompress(b"".join(packed)) == body
