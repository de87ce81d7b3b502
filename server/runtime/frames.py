"""The runtime's output: one frame per tick into the shared-memory ring (seqlock-guarded
slots, `server.runtime.shared`), and a row of the recording on a fixed grid of CPG time."""

from __future__ import annotations

import math
import time

import numpy as np

from server.runtime.shared import (FLAG_CONVERGED, FLAG_FAULT, FLAG_HELD, FLAG_LIMITS_PENDING,
                                   FLAG_PROGRAM, FLAG_RECOVERED, FLAG_SETTLED, HOLD_ID,
                                   PROGRAM_STATES, REST_ID, Header)
from server.station import STATES


class FrameWriter:
    """Publishes the runtime's state (a part of `server.runtime.tick.Runtime`, whose state it
    reads: the output `y`, `dy`, `ddy`, the arm `mq`, `mdq`, `setpoint`, `program`, flags)."""

    def write_frame(self) -> None:
        """Publish the current output as frame `seq` (seqlock-guarded slot), and record it."""
        L, shared, osc = self.layout, self.shared, self.osc
        ee = self.robot.forward_kinematics(self.y)
        setpoint, resume, program = self.setpoint, self.resume_to, self.program
        flags = 0
        if setpoint.held:
            flags |= FLAG_HELD
        if self.fault:
            flags |= FLAG_FAULT
        if program is not None and program.state == "running":
            flags |= FLAG_PROGRAM
        if self.recovered:
            flags |= FLAG_RECOVERED
        if self.lyapunov < self.settings.converged_threshold:
            flags |= FLAG_CONVERGED
        if self._pending_limits is not None:
            flags |= FLAG_LIMITS_PENDING
        if self.settled:
            flags |= FLAG_SETTLED
        t, phase = float(osc.t), float(osc.phase)
        period = math.nan if setpoint.period is None else setpoint.period
        row = shared.begin_frame(self.seq)
        row[L.SEQ] = self.seq
        row[L.T] = t
        row[L.PHASE] = phase
        row[L.MOTION] = HOLD_ID if setpoint.held else setpoint.motion
        row[L.PERIOD] = period
        row[L.GAMMA] = setpoint.gamma
        row[L.LYAPUNOV] = self.lyapunov
        row[L.FLAGS] = flags
        row[L.PROGRAM_STATE] = PROGRAM_STATES.index(program.state) if program is not None else 0
        row[L.PROGRAM_INDEX] = program.next_index if program is not None else 0
        row[L.PROGRAM_ELAPSED] = program.elapsed if program is not None else 0.0
        row[L.RESUME_MOTION] = math.nan if resume is None else resume.motion
        row[L.RESUME_PERIOD] = math.nan if resume is None or resume.period is None else resume.period
        row[L.PSI_MODE] = self._psi_codes.get(str(getattr(osc, "psi_mode", "unknown")), 2)
        row[L.APPLIED] = self.applied
        row[L.LIMITS] = self.limits_id
        row[L.STATION] = STATES.index(self.station)
        row[L.PROGRAM_MARK] = program.mark_elapsed if program is not None else 0.0
        row[L.PROGRAM_CYCLES] = program.cycles if program is not None else 0.0
        row[L.PROGRAM_ID] = program.program_id if program is not None else 0
        row[L.q] = self.y
        row[L.dq] = self.dy
        row[L.ddq] = self.ddy
        row[L.ee] = ee
        row[L.mq] = self.mq
        row[L.mdq] = self.mdq
        shared.commit_frame(self.seq, time.monotonic_ns())
        if t + 1e-9 >= self._next_record_t:
            # rows on a fixed grid of CPG time, so late ticks do not stretch the spacing
            every = self._record_every
            self._next_record_t = (math.floor(t / every + 1e-6) + 1) * every
            resting = setpoint.motion == HOLD_ID and not setpoint.held
            self._record(t, phase, REST_ID if resting else row[L.MOTION], period, ee)

    def _record(self, t: float, phase: float, motion: float, period: float, ee: np.ndarray) -> None:
        program = self.program
        set_index = None if program is None else program.current_set()
        R, shared = self.shared.rec_layout, self.shared
        header = shared.header
        count = int(header[Header.REC_COUNT])
        rec = shared.recording[count % shared.geometry.recording_rows]
        rec[R.T], rec[R.PHASE], rec[R.MOTION], rec[R.PERIOD] = t, phase, motion, period
        rec[R.q], rec[R.dq], rec[R.ddq] = self.y, self.dy, self.ddy
        rec[R.ee], rec[R.mq], rec[R.mdq] = ee, self.mq, self.mdq
        rec[R.SETTLED] = 1.0 if self.settled else 0.0
        if set_index is None:
            rec[R.PROGRAM], rec[R.SET], rec[R.REPS] = 0.0, 0.0, 0.0
        else:
            rec[R.PROGRAM], rec[R.SET], rec[R.REPS] = program.program_id, set_index + 1, program.cycles
        header[Header.REC_COUNT] = count + 1
