"""Sessions: start, play sets in, end, read; and take up those an earlier run left behind.

Starting a session makes the patient's limits the bounds (`Controller.set_limits`), adds their
saved exercises, and starts a `SessionRecorder` thread that drains the runtime's recording ring
(`controller.recording.rows_since`, at ICPG_RECORD_RATE Hz) into the session's CSV file, with a
`Checkpointer` writing its recovery points; ending it restores the robot's limits
(`Controller.reset_limits`), stops the recorder and queues the report (`Reports`). One session
at a time. A session may have a goal (one line of the therapist's, `server.therapy.goal`), given
at its start and changeable at any time after. Every refusal is a CommandError recorded in the
history.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

from server.records import JSONObject
from server.storage import StorageError
from server.storage.therapy import SessionRecord
from server.therapy.context import (REPORTING, RUNNING, ActiveSession, RequestBody,
                                    TherapyContext, one_line)
from server.therapy.exercises import Exercises
from server.therapy.goal import clean_goal
from server.therapy.recorder import POLL_S, SessionRecorder, count_rows
from server.therapy.recovery import Checkpointer
from server.therapy.reports import Reports
from server.therapy.views import SessionStarted, SessionView, session_view
from server.validation import CommandError

if TYPE_CHECKING:
    from server.records import ExerciseSet

log = logging.getLogger(__name__)


class Sessions:
    """The therapy sessions (see the module doc)."""

    def __init__(self, ctx: TherapyContext, exercises: Exercises, reports: Reports) -> None:
        self.ctx = ctx
        self._exercises = exercises
        self._reports = reports

    def _poll_s(self) -> float:
        return min(POLL_S, self.ctx.controller.settings.record_seconds / 4)

    # ---------------------------------------------------------------- after a restart
    def take_up_left(self) -> None:
        """Continue the session a crash interrupted (the controller restored it) and queue the
        reports of sessions an earlier run of this station left running or unreported."""
        ctx = self.ctx
        try:
            left = ctx.sessions.list(states=(RUNNING, REPORTING), station_only=True)
        except StorageError as exc:
            log.error("therapy: sessions not read at start: %s", exc)
            return
        recovered = ctx.controller.recovered
        for session in left:
            if recovered is not None and session.id == recovered.session \
                    and session.state == RUNNING:
                self._continue(session)
                continue
            if session.state == RUNNING:
                ended = self._file_time(session)
                rows = self._file_rows(session)
                ctx.sessions.update(session.id, state=REPORTING, ended=ended, rows=rows,
                                    error="the service stopped during the session")
            self._reports.queue(session.id)

    def _continue(self, session: SessionRecord) -> None:
        """Take up again the session a crash interrupted (the controller restored its limits,
        exercises and program): record on into its file; Resume continues it."""
        ctx = self.ctx
        c = ctx.controller
        if c.recording is None:
            raise RuntimeError("the therapy service starts after the runtime (its recording)")
        recorder = SessionRecorder(c.recording, ctx.data_dir / session.recording,
                                   0, self._poll_s(), append=True)  # the new runtime's rows, all
        checkpointer = Checkpointer(c.data_dir, session.id, c, recorder)
        ctx.active = ActiveSession(session.id, session.patient_id, recorder, checkpointer)
        ctx.record("session", "server", f"session {session.id} of patient "
                   f"{session.patient_id} continued after a restart ({recorder.rows} rows "
                   "recorded before it); the arm is still until Resume",
                   {"session": session.id})

    def _file_rows(self, session: SessionRecord) -> int:
        try:
            return count_rows(self.ctx.data_dir / session.recording) if session.recording else 0
        except OSError:
            return session.rows

    def _file_time(self, session: SessionRecord) -> float:
        try:
            return (self.ctx.data_dir / session.recording).stat().st_mtime
        except OSError:
            return session.started

    def stop(self) -> None:
        """Stop a running session's recorder and recovery points (the next start continues it)."""
        with self.ctx.lock:
            active, self.ctx.active = self.ctx.active, None
        if active is not None:
            try:
                active.checkpointer.stop(keep=True)     # the next start continues the session
                active.recorder.stop()
                self.ctx.sessions.update(active.session_id, rows=active.recorder.rows,
                                         lost=active.recorder.lost)
            except Exception:  # noqa: BLE001
                log.exception("therapy: the running session's recording did not close cleanly")

    # ---------------------------------------------------------------- reads
    def get(self, session_id: int) -> SessionView:
        """The session, with the running one's rows and lost samples counted up to now."""
        s = self.ctx.session(session_id)
        out = session_view(s)
        active = self.ctx.active
        if active is not None and active.session_id == s.id:
            out["rows"], out["lost"] = active.recorder.rows, active.recorder.lost
        return out

    def list_all(self, patient_id: int | None = None) -> list[SessionView]:
        return [session_view(s) for s in self.ctx.sessions.list(patient_id=patient_id)]

    # ---------------------------------------------------------------- a session's life
    def start(self, patient_id: int, *, goal: str | None = None,
              client: str) -> SessionStarted:
        """Make the patient's limits the bounds, add their saved exercises, start recording;
        `goal`: the session's goal (cleaned here, `server.therapy.goal.clean_goal`; 422 when too
        long), None for none."""
        ctx = self.ctx
        request: RequestBody = {"patient": patient_id, "goal": goal is not None}
        goal = self._checked_goal(goal, client, request)
        c = ctx.controller
        with ctx.lock:
            try:
                patient = ctx.patients.get(patient_id)
                if patient is None:
                    raise CommandError(422, f"patient: no patient with id {patient_id}",
                                       {"key": "patient"})
                if ctx.active is not None:
                    raise CommandError(409, f"session {ctx.active.session_id} is running: end "
                                            "it first (one session at a time)",
                                       {"session": ctx.active.session_id})
                if c.recording is None:
                    raise CommandError(503, "the runtime has not started: no recording yet",
                                       {"runtime": "down"})
            except CommandError as exc:
                raise ctx.refuse("session", client, exc, request) from None
            recording = c.recording
            lim = patient.limits
            c.set_limits(lim["lower"], lim["upper"], lim["max_velocity"], client=client)
            c.patient = patient_id              # on the station: their exercises may play
            cursor = recording.count()          # from the hold that brings the arm inside
            started = time.time()
            try:
                skipped = self._exercises.readd(patient_id, client)
                session_id = ctx.sessions.create(patient_id, limits=lim, started=started,
                                                 goal=goal)
                relative = f"session-{session_id}/recording.csv"
                ctx.sessions.update(session_id, recording=relative)
                recorder = SessionRecorder(recording, ctx.data_dir / relative, cursor,
                                           self._poll_s())
            except (StorageError, OSError) as exc:
                # undone: the bounds and the station's patient as they were
                c.patient = None
                try:
                    c.reset_limits(client=client)
                except CommandError:
                    log.exception("therapy: limits not reset after a failed session start")
                raise CommandError(503, f"the session was not started: {one_line(exc)}",
                                   {"storage": "unavailable"}) from None
            checkpointer = Checkpointer(c.data_dir, session_id, c, recorder)
            ctx.active = ActiveSession(session_id, patient_id, recorder, checkpointer)
        ctx.record("session", client, f"session {session_id} of patient {patient_id} started",
                   request | {"session": session_id})
        return {**self.get(session_id), "exercises_skipped": skipped}

    def set_goal(self, session_id: int, goal: str | None, *, client: str) -> SessionView:
        """Change the goal of session `session_id` (cleaned as at the start; None: no goal),
        whatever its state: running, ended or reported (its report page shows the goal as it is
        when served; 404 when there is no such session, 422 when the goal is too long)."""
        request: RequestBody = {"session": session_id, "goal": goal is not None}
        goal = self._checked_goal(goal, client, request)
        if not self.ctx.sessions.update(session_id, goal=goal):
            self.ctx.session(session_id)            # 404: no such session
        self.ctx.record("session", client, f"session {session_id}: goal "
                        f"{'set' if goal is not None else 'cleared'}", request)
        return self.get(session_id)

    def _checked_goal(self, goal: str | None, client: str, request: RequestBody) -> str | None:
        """`goal` cleaned (`clean_goal`), or a 422 naming `goal`, recorded as a refusal."""
        try:
            return clean_goal(goal)
        except ValueError as exc:
            raise self.ctx.refuse("session", client, CommandError(
                422, f"goal: {exc}", {"key": "goal"}), request) from None

    def end(self, session_id: int, *, client: str) -> SessionView:
        """Restore the robot's limits, stop the recorder, queue the report (409 when the
        session is not the one running; a failed limits reset leaves it running)."""
        ctx = self.ctx
        request: RequestBody = {"session": session_id}
        with ctx.lock:
            active = self._running(session_id, "session", client, request)
            ctx.controller.reset_limits(client=client)
            ctx.controller.patient = None
            ctx.active = None
            active.checkpointer.stop()
            active.recorder.stop()
            ctx.sessions.update(session_id, state=REPORTING, ended=time.time(),
                                rows=active.recorder.rows, lost=active.recorder.lost)
        ctx.record("session", client, f"session {session_id} ended", request)
        self._reports.queue(session_id)
        return self.get(session_id)

    def run_sets(self, session_id: int, sets: Sequence[ExerciseSet], *, rest_s: float = 0.0,
                 client: str) -> JSONObject:
        """Play a program of sets (`server.records.ExerciseSet`: exercise, period, repetitions
        or minutes) in the running session `session_id`, with `rest_s` s of rest between sets
        (`Controller.start_sets`; 409 when the session is not the one running). Answers the
        controller's `ProgramResult` with the session's id (`session`)."""
        request: RequestBody = {"session": session_id}
        with self.ctx.lock:
            self._running(session_id, "program", client, request)
        result = self.ctx.controller.start_sets(list(sets), rest_s=rest_s, client=client)
        return result | {"session": session_id}

    def _running(self, session_id: int, kind: str, client: str,
                 request: RequestBody) -> ActiveSession:
        """The running session `session_id` (lock held): 404 when there is none with that id,
        409 (recorded as a refusal of `kind`) when it is not the one running."""
        s = self.ctx.session(session_id)
        active = self.ctx.active
        if active is None or active.session_id != session_id:
            raise self.ctx.refuse(kind, client, CommandError(
                409, f"session {session_id} is not running (state {s.state})",
                {"state": s.state}), request)
        return active


__all__ = ["Sessions"]
