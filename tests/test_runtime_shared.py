"""The shared-memory frame ring: a reader never sees a torn frame, even with the writer (another
process) writing as fast as it can; the recording and the timing windows read back; segments
are unlinked by their owner."""

from __future__ import annotations

import multiprocessing
import os
import time

import numpy as np
import pytest

from server.runtime.shared import Geometry, Header, SharedState
from tests.runtime_support import write_frames_flat_out


def test_a_reader_never_sees_a_torn_frame_while_the_writer_runs_flat_out():
    shared = SharedState.create(Geometry(n=7, slots=4, timing_window=16, recording_rows=16))
    try:
        ctx = multiprocessing.get_context("spawn")
        writer = ctx.Process(target=write_frames_flat_out, args=(shared.name, 3.0))
        writer.start()
        out = np.empty(shared.layout.width)
        reads, distinct, last = 0, set(), -1
        deadline = time.monotonic() + 30
        while shared.head() < 1 and time.monotonic() < deadline:
            time.sleep(0.001)
        while writer.is_alive() or reads == 0:
            seq = shared.read_latest(out)
            if seq < 0:
                continue
            # every field of a whole frame equals its seq; a torn one mixes two frames
            assert np.all(out == float(seq)), f"torn frame at seq {seq}: {np.unique(out)}"
            assert seq >= last                       # never older than a frame already read
            last = seq
            reads += 1
            distinct.add(seq)
        writer.join(10)
        assert writer.exitcode == 0
        written = int(shared.header[Header.HEARTBEAT_NS])
        # with only 4 slots the writer laps the reader constantly: the retry path ran
        assert reads > 10_000 and len(distinct) > 1000 and written > len(distinct)
    finally:
        shared.close()


def test_the_recording_ring_keeps_the_newest_rows_in_order():
    shared = SharedState.create(Geometry(n=2, slots=4, timing_window=8, recording_rows=5))
    try:
        for k in range(12):
            row = shared.recording[k % 5]
            row[:] = k
            shared.header[Header.REC_COUNT] = k + 1
        rows = shared.copy_recording()
        # rows 7..11 exist; the oldest is dropped as a margin against a row being written
        assert rows[:, 0].tolist() == [8.0, 9.0, 10.0, 11.0]
    finally:
        shared.close()


def test_an_attached_reader_and_the_owner_close_and_the_segment_is_unlinked():
    shared = SharedState.create(Geometry(n=3))
    path = f"/dev/shm/{shared.name.lstrip('/')}"
    assert os.path.exists(path)
    other = SharedState.attach(shared.name)
    assert other.geometry == shared.geometry
    other.close()
    assert os.path.exists(path)                      # a reader does not unlink
    shared.close()
    assert not os.path.exists(path)


def test_attaching_to_a_foreign_segment_is_refused():
    from multiprocessing import shared_memory

    foreign = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ValueError, match="not an icpg runtime segment"):
            SharedState.attach(foreign.name)
    finally:
        foreign.close()
        foreign.unlink()
