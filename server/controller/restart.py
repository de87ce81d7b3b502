"""What the runtime does by itself, and restarts: its events, its death, and crash recovery.

The supervisor's reader thread delivers the runtime's own events (a program's step or end, a
fault: recorded here; after a fault the bounds follow the runtime's). Its watchdog thread
reports a death: recorded, and a new runtime starts `still` at the last published posture,
with what Resume continues (the motion, the program paused with its progress), never resuming
by itself. A recovery point (`server.therapy.recovery`) is what a restart of the whole service
needs to continue a session; `restore_*` take one up before the first runtime starts.
"""

from __future__ import annotations

import dataclasses
import logging
import time

from server.config import Settings
from server.controller.catalogue import MotionCatalogue
from server.controller.program import NO_PROGRAM, REST_MOTION, compile_entries
from server.controller.readmodel import ReadModel
from server.controller.recorder import Recorder
from server.runtime.commands import InitialState, ProgramProgress, RuntimeEvent
from server.runtime.commands import Setpoint as RuntimeSetpoint
from server.runtime.reader import HOLD_MOTION, Snapshot
from server.runtime.shared import HOLD_ID
from server.station import State as StationState
from server.storage import Event
from server.therapy import recovery
from server.validation import ResolvedEntry

__all__ = ["Recovery"]

log = logging.getLogger(__name__)


class Recovery:
    """Follows the runtime (`on_runtime_event`, `on_death`) and restarts it where it was.

    Args:
        settings: the service settings (loop rate).
        catalogue: the motions and bounds (by name, for recovery points).
        read: the read model (the newest snapshot, the program, where a runtime starts).
        recorder: records what the runtime did.
    """

    def __init__(self, settings: Settings, catalogue: MotionCatalogue, read: ReadModel,
                 recorder: Recorder) -> None:
        self.settings = settings
        self.catalogue = catalogue
        self.read = read
        self.recorder = recorder

    # ---------------------------------------------------------------- from the runtime
    def follow_runtime_limits(self) -> None:
        """After a fault the runtime drops bounds it was settling into: check with its own."""
        catalogue = self.catalogue
        snapshot = self.read.snapshot()
        if snapshot is not None and snapshot.limits_id != catalogue.limits_id \
                and not snapshot.limits_pending and snapshot.limits_id in catalogue.limits_by_id:
            log.warning("limits %d were dropped by a fault; limits %d stay in force",
                        catalogue.limits_id, snapshot.limits_id)
            catalogue.use_limits(catalogue.limits_by_id[snapshot.limits_id], snapshot.limits_id,
                                 self.read.supervisor)

    def on_runtime_event(self, event: RuntimeEvent) -> None:
        """Supervisor's reader thread: record what the runtime did by itself."""
        read = self.read
        if event.kind == "fault":
            self.follow_runtime_limits()
            read.faults.note(event.message, event.t, int(event.request.get("count", 0)))
            log.error("loop fault: %s", event.message)
        # the station each runtime event comes from (docs/safety.md: settled, a program's step
        # or end); a fault may come from any
        was = {"limits": "settling", "program_step": "moving",
               "program_end": "moving"}.get(event.kind)
        previous = read.runtime_setpoint(event.previous, was)
        # the station the event led to (its frame is published before the event is sent)
        new = read.runtime_setpoint(event.new, read.station().value)
        b = previous.model_dump() if previous else {}
        a = new.model_dump() if new else {}
        client = "program" if event.kind.startswith("program") else "runtime"
        if client == "program" and read.program_client:
            client = f"program:{read.program_client}"
        self.recorder.quietly(Event(kind=event.kind, accepted=event.accepted, client=client,
                                    status_code=200 if event.accepted else 500,
                                    message=event.message, request=dict(event.request),
                                    changed=[k for k in b if b.get(k) != a.get(k)],
                                    previous=b, new=a))

    def on_death(self, exitcode: int | None) -> InitialState | None:
        """Watchdog thread: the runtime died. Record it and say where its successor starts:
        holding the last published posture (never resuming by itself); None (no restart) when
        the service is stopping or the runtime was stopped from outside."""
        read = self.read
        snapshot = read.snapshot()
        read.faults.note(f"the runtime process died (exit code {exitcode})",
                         snapshot.frame.t if snapshot else 0.0, 0)
        message = (f"the runtime process died (exit code {exitcode}); starting a new one that "
                   "holds the last posture" if exitcode != 0 else
                   "the runtime process was stopped from outside (SIGTERM); not restarted")
        self.recorder.quietly(Event(kind="runtime_died", accepted=False, client="server",
                                    status_code=503, message=message,
                                    previous=read.setpoint().model_dump()))
        if read.stopped or exitcode == 0:
            # a clean exit nobody here asked for is a SIGTERM to the runtime (e.g. a service
            # manager stopping the whole group): the service is going down, do not restart
            return None
        if snapshot is None:
            gamma = read.initial.setpoint.gamma
            return dataclasses.replace(read.initial, setpoint=RuntimeSetpoint(
                HOLD_ID, None, gamma, held=True))
        initial = self.initial_after(snapshot)
        if initial.program is None:
            read.program = NO_PROGRAM
        return initial

    def initial_after(self, snapshot: Snapshot) -> InitialState:
        """Where a new runtime starts after `snapshot`, the last frame of the one that died:
        `still` at that posture, with what Resume continues (the motion, the program paused
        with its progress), and seq and CPG time carrying on."""
        frame = snapshot.frame
        gamma = snapshot.gamma
        motions = self.catalogue.motions
        rest = RuntimeSetpoint(HOLD_ID, None, gamma)
        resume: RuntimeSetpoint | None
        if snapshot.held:
            name, period = snapshot.resume_motion, snapshot.resume_period
        else:
            name, period = frame.motion, frame.period
        if name == HOLD_MOTION:                       # a program's rest
            resume = rest
        else:
            resume = (RuntimeSetpoint(motions[name].id, period, gamma)
                      if name in motions else None)
        commands = self.read.program.commands
        program = None
        if snapshot.program_state in ("running", "paused") and commands:
            program = ProgramProgress(entries=commands, next_index=snapshot.program_index,
                                      elapsed=snapshot.program_elapsed,
                                      mark_elapsed=snapshot.program_mark,
                                      cycles=snapshot.program_cycles,
                                      program_id=snapshot.program_id)
        if snapshot.station == StationState.STILL and not snapshot.recovered:
            resume = None                             # it was still: nothing to continue
        dt = self.settings.dt
        return InitialState(position=tuple(frame.q.tolist()), velocity=tuple(frame.dq.tolist()),
                            setpoint=RuntimeSetpoint(HOLD_ID, None, gamma, held=True),
                            resume=resume, recovered=True, program=program,
                            seq=frame.seq + 1, t=frame.t + dt, phase=frame.phase + dt)

    # ---------------------------------------------------------------- recovery points
    def point(self, session_id: int, patient: int | None) -> recovery.RecoveryPoint | None:
        """What a restart needs to continue session `session_id` of `patient` (None before the
        first frame, while the runtime is down, or when no patient is on the station)."""
        read = self.read
        snapshot = read.snapshot()
        if snapshot is None or patient is None or not read.supervisor.alive:
            return None
        frame = snapshot.frame
        catalogue = self.catalogue
        names = list(catalogue.names)
        commands = read.program.commands
        program = None
        if snapshot.program_state in ("running", "paused") and commands:
            program = recovery.SavedProgram(
                entries=[recovery.SavedEntry(t=e.t, motion=REST_MOTION if e.motion == HOLD_ID
                                             else names[e.motion], period=e.period,
                                             after_cycles=e.after_cycles, after_s=e.after_s,
                                             set_index=e.set_index)
                         for e in commands],
                next_index=snapshot.program_index, elapsed=snapshot.program_elapsed,
                mark_elapsed=snapshot.program_mark, cycles=snapshot.program_cycles,
                client=read.program_client, program_id=snapshot.program_id)
        resume = self.initial_after(snapshot).resume
        motions = catalogue.motions
        return recovery.RecoveryPoint(
            session=session_id, patient=patient, wall=time.time(), seq=frame.seq,
            t=frame.t, phase=frame.phase, q=frame.q.tolist(), gamma=snapshot.gamma,
            limits=catalogue.as_lists(),
            motions=[recovery.SavedMotion(name=d.name, offset=list(d.offset),
                                          cos=[list(r) for r in d.cos],
                                          sin=[list(r) for r in d.sin], period=d.period,
                                          description=motions[d.name].description,
                                          owner=motions[d.name].owner)
                     for d in catalogue.added],
            resume_motion=None if resume is None else (
                REST_MOTION if resume.motion == HOLD_ID else names[resume.motion]),
            resume_period=None if resume is None else resume.period, program=program)

    def restore_bounds(self, point: recovery.RecoveryPoint) -> None:
        """Before the first runtime starts, the first half of continuing `point`'s session:
        its motions and the patient's limits (raises CommandError when they do not fit)."""
        catalogue = self.catalogue
        catalogue.restore(point.motions)
        limits = catalogue.check_limits(point.limits["lower"], point.limits["upper"],
                                        point.limits["max_velocity"])
        catalogue.use_limits(limits, 1, self.read.supervisor)

    def restore_start(self, point: recovery.RecoveryPoint) -> None:
        """The second half: a runtime that starts still at the point's posture with the program
        paused, seq and CPG time carrying on (raises KeyError for a motion it does not know)."""
        read, motions = self.read, self.catalogue.motions

        def motion_id(name: str) -> int:
            return HOLD_ID if name == REST_MOTION else motions[name].id

        resume = None
        if point.resume_motion is not None:
            resume = RuntimeSetpoint(motion_id(point.resume_motion), point.resume_period,
                                     point.gamma)
        program = None
        if point.program is not None:
            p = point.program
            read.program = compile_entries(
                ResolvedEntry(t=e.t, motion=None if e.motion == REST_MOTION
                              else motions[e.motion], period=e.period,
                              after_cycles=e.after_cycles, after_s=e.after_s,
                              set_index=e.set_index)
                for e in p.entries)
            read.program_client = p.client
            program = ProgramProgress(entries=read.program.commands, next_index=p.next_index,
                                      elapsed=p.elapsed, mark_elapsed=p.mark_elapsed,
                                      cycles=p.cycles, program_id=p.program_id)
        # time went on while the service was down: so do seq and CPG time, never back
        down_s = max(0.0, time.time() - point.wall)
        read.initial = InitialState(
            position=tuple(point.q), velocity=None,
            setpoint=RuntimeSetpoint(HOLD_ID, None, point.gamma, held=True), resume=resume,
            recovered=True, program=program,
            seq=point.seq + 1 + int(down_s * self.settings.loop_rate),
            t=point.t + down_s, phase=point.phase)
        self.catalogue.publish_motions(read.supervisor)
        log.warning("continuing session %d of patient %d that a crash interrupted: the arm is "
                    "still; Resume continues it", point.session, point.patient)
