"""Making session reports in the background: a one-thread queue that turns an ended session's
recording into its measures, figures and HTML page (`server.therapy.report`), then marks the
session `reported` (or `failed`, with the reason).

The report of a session is `therapy/session-<id>/report.html` with `figures/*.png` beside it.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import cpg
import numpy as np

from server.storage import StorageError
from server.storage.therapy import SessionRecord
from server.therapy.context import FAILED, REPORTED, TherapyContext, one_line
from server.therapy.report.pages import local_time, who_words
from server.therapy.segments import Plans, exercise_segments, plans_from_history

if TYPE_CHECKING:
    from motions.robots import Robot
    from server.therapy.report import SessionEvent

log = logging.getLogger(__name__)

#: the newest program rows of the history a report looks for its sets' plans in
PROGRAM_ROWS = 500


class Reports:
    """The report queue (see the module doc): `queue(id)` after a session ends, `stop()` at
    shutdown (a report being made finishes; queued ones are made at the next start)."""

    def __init__(self, ctx: TherapyContext) -> None:
        self.ctx = ctx
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="icpg-report")
        self._robot: Robot | None = None

    def queue(self, session_id: int) -> None:
        try:
            self._pool.submit(self._make, session_id)
        except RuntimeError:       # shutting down: the next start makes it
            pass

    def stop(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _robot_for_reports(self) -> Robot:
        # its own model and data: Pinocchio's Data must not be shared between threads
        if self._robot is None:
            from motions.robots import load_robot

            self._robot = load_robot(self.ctx.controller.robot.name)
        return self._robot

    def _make(self, session_id: int) -> None:
        """Report thread: measures, figures and the HTML page of a session."""
        from server.therapy.report import read_recording, render_session_report

        ctx = self.ctx
        try:
            s = ctx.sessions.get(session_id)
            if s is None:
                return
            patient = ctx.patients.get(s.patient_id)
            folder = ctx.session_dir(session_id)
            rec = read_recording(ctx.data_dir / s.recording)
            if len(rec) < 2:
                raise ValueError(f"the session recorded {len(rec)} sample(s); a report needs 2")
            robot = self._robot_for_reports()
            label = local_time(s.started, ctx.controller.settings.time_zone)
            segments = exercise_segments(rec, ctx.patients, ctx.controller.library,
                                         self._plans(rec.program))
            events = self._session_events(s)
            report = render_session_report(
                rec, segments, cpg.JointLimits(**s.limits), robot, str(folder / "figures"),
                title=f"Session {session_id}", patient=patient.code if patient else "",
                label=label, csv_href="recording.csv", img_prefix="figures/",
                robot_limits=robot.limits, events=events, started=s.started,
                clinic=ctx.controller.settings.clinic, therapist=started_by(events),
                goal=s.goal)
            (folder / "report.html").write_text(report.html, encoding="utf-8")
            ctx.sessions.update(session_id, state=REPORTED, metrics=report.metrics.to_dict(),
                                summary=report.metrics.summary().to_dict())
        except Exception as exc:  # noqa: BLE001 - the session says why it has no report
            log.warning("therapy: no report for session %d: %s", session_id, one_line(exc))
            try:
                ctx.sessions.update(session_id, state=FAILED, error=one_line(exc))
            except StorageError:
                log.exception("therapy: session %d not marked failed", session_id)

    def _plans(self, programs: np.ndarray) -> Plans:
        """The planned sets of the programs a recording played (by id), from the history's
        newest program rows (none when it cannot be read: the sets are named without them)."""
        wanted = {int(p) for p in np.unique(programs) if p > 0}
        if not wanted:
            return {}
        try:
            items = self.ctx.history.page(kind="program", accepted=True,
                                          limit=PROGRAM_ROWS)["items"]
        except StorageError as exc:
            log.warning("therapy: the sets of a report are named without their plan: %s", exc)
            return {}
        return {k: v for k, v in plans_from_history(items).items() if k in wanted}

    def _session_events(self, s: SessionRecord) -> list[SessionEvent]:
        """The history between the session's start and end (commands, refusals, faults)."""
        from server.therapy.report import SessionEvent

        end = s.ended if s.ended is not None else time.time()
        try:
            items = self.ctx.history.between(s.started - 1.0, end + 1.0)
        except StorageError as exc:
            log.warning("therapy: session %d report without its history: %s", s.id, exc)
            return []
        return [SessionEvent(ts=i["ts"], kind=i["kind"], accepted=i["accepted"],
                             client=i["client"], message=i["message"],
                             request=i["request"] if isinstance(i["request"], dict) else {},
                             new=i["new"]) for i in items]


def started_by(events: list[SessionEvent]) -> str:
    """Who started the session, in the report's words ("console Ann"): the client of its first
    accepted `session` row ("" when the history has none)."""
    for e in events:
        if e.kind == "session" and e.accepted and "started" in e.message:
            return who_words(e.client)
    return ""


__all__ = ["Reports", "started_by"]
