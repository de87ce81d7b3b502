"""What the parts of the therapy service share: the controller, the stores, the data folder, the
running session (under one lock), the look-ups that answer 404 and the history's notes and
refusals.

Files live in the data folder (`data_dir`): `session-<id>/recording.csv`, `report.html` and
`figures/*.png`; `patient-<id>/figures/trend.png`.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from server.storage.therapy import PatientRecord, PatientStore, SessionRecord, SessionStore
from server.therapy.recorder import SessionRecorder
from server.therapy.recovery import Checkpointer
from server.validation import CommandError

if TYPE_CHECKING:
    from server.controller import Controller
    from server.storage import History

#: session states
RUNNING, REPORTING, REPORTED, FAILED = "running", "reporting", "reported", "failed"

#: what a client asked for, as the history keeps it (the controller's `note` and `refuse`)
RequestBody = dict[str, object]


@dataclass
class ActiveSession:
    """The session that runs now: its recorder and the writer of its recovery points."""

    session_id: int
    patient_id: int
    recorder: SessionRecorder
    checkpointer: Checkpointer


class TherapyContext:
    """The state the parts share: the controller, its open `history` and the therapy stores on
    the same database, the data folder. `lock` guards `active` and every change that depends on it
    (a session starting or ending, a patient's limits or deletion)."""

    def __init__(self, controller: Controller, history: History, data_dir: Path) -> None:
        self.controller = controller
        self.history = history
        self.patients = PatientStore(history)
        self.sessions = SessionStore(history)
        self.data_dir = data_dir
        self.lock = threading.RLock()
        self.active: ActiveSession | None = None

    def session_dir(self, session_id: int) -> Path:
        return self.data_dir / f"session-{session_id}"

    def patient_dir(self, patient_id: int) -> Path:
        return self.data_dir / f"patient-{patient_id}"

    def running_session_of(self, patient_id: int) -> int | None:
        """The id of the patient's running session, or None."""
        active = self.active
        return active.session_id if active and active.patient_id == patient_id else None

    def patient(self, patient_id: int) -> PatientRecord:
        """The stored patient, or CommandError 404."""
        p = self.patients.get(patient_id)
        if p is None:
            raise CommandError(404, f"no patient with id {patient_id}", {"key": "id"})
        return p

    def session(self, session_id: int) -> SessionRecord:
        """The stored session, or CommandError 404."""
        s = self.sessions.get(session_id)
        if s is None:
            raise CommandError(404, f"no session with id {session_id}", {"key": "id"})
        return s

    def record(self, kind: str, client: str, message: str, request: RequestBody) -> None:
        """Write what a client did to the history."""
        # as before: in the history; the console's feed hears of sessions through its panel
        self.controller.note(kind, client=client, message=message, request=request,
                             tell_listeners=False)

    def refuse(self, kind: str, client: str, exc: CommandError,
               request: RequestBody | None = None) -> CommandError:
        """Record the refusal `exc` in the history like the controller's own; returns it to raise."""
        self.controller.refuse(kind, client=client, status_code=exc.status_code,
                               message=exc.message, request=request or {})
        return exc


def one_line(exc: BaseException, limit: int = 500) -> str:
    """An exception's message on one line, at most `limit` characters."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:limit]


__all__ = ["FAILED", "REPORTED", "REPORTING", "RUNNING", "ActiveSession", "RequestBody",
           "TherapyContext", "one_line"]
