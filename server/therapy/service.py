"""The therapy service: patients, live-designed exercises, sessions and their reports, wired to
the controller. One per app (`icpg serve` builds it and passes it to `server.app.create_app`,
whose lifespan starts and stops it); the REST routes (`server.routes.therapy`) and the console
call its methods.

`TherapyService` is the front; each job is a part of its own, sharing a
`server.therapy.context.TherapyContext` (the controller, the stores, the data folder, the
running session):

- `patients.Patients`: a pseudonymous code, free notes, and the patient's joint limits (rad,
  rad/s), checked against the robot's (`limits.check_limits`), given or derived from the
  patient's reach (`reach`: a region in cm and a top hand speed; `reach_limits`);
- `exercises.Exercises`: a form built against the patient's limits in the build worker
  process, added to the motions every client can play and saved to the patient;
- `sessions.Sessions`: the patient's limits as the bounds, a `recorder.SessionRecorder` thread
  draining the runtime's recording ring into the session's CSV file, the report queued at the
  end; a session a crash interrupted is taken up again at the next start;
- `reports.Reports`: the report thread (`segments` cuts the recording into exercises,
  `server.therapy.report` measures and draws them);
- `pages.Pages`: the report pages, figures and recording files.

Files live in the data folder beside the SQLite history (or the user's data folder when the
history is a database server): `therapy/session-<id>/recording.csv`, `report.html` and
`figures/*.png`; `therapy/patient-<id>/trend.png`.

Every refusal is a `server.validation.CommandError` (the app answers it) and is recorded in
the history like the controller's own; a failure of the database is the
`server.storage.StorageError` the app answers with 503.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from server.records import JSONObject
from server.therapy.context import TherapyContext
from server.therapy.exercises import Exercises
from server.limits import LimitsLike
from server.therapy.pages import Pages
from server.therapy.patients import Patients
from server.therapy.reports import Reports
from server.therapy.sessions import Sessions
from server.therapy.views import (ExerciseBuilt, PatientDeleted, PatientView, SavedExercise,
                                  SessionStarted, SessionView)
from server.validation import CommandError

if TYPE_CHECKING:
    from motions.exercises import Exercise
    from server.controller import Controller
    from server.records import ExerciseSet
    from server.therapy.reach import Reach

log = logging.getLogger(__name__)


def not_started() -> CommandError:
    """The refusal of a call before `TherapyService.start()` (503)."""
    return CommandError(503, "the therapy service has not started", {"therapy": "down"})


@dataclass(frozen=True)
class _Parts:
    patients: Patients
    exercises: Exercises
    sessions: Sessions
    reports: Reports
    pages: Pages


class TherapyService:
    """Patients, exercises, sessions and reports on top of a `Controller` (see the module doc).

    Build with `TherapyService(controller)`; `start()` at service start, after the controller's
    (binds the stores to its history, spawns the build worker in the background, resumes reports
    an earlier run left unfinished), `stop()` at
    shutdown (stops a running session's recorder; its report is made at the next start). A
    call before `start()` is refused with 503."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self._parts: _Parts | None = None       # built at start(): they need the open history

    # ---------------------------------------------------------------- lifecycle
    @property
    def started(self) -> bool:
        return self._parts is not None

    def start(self) -> None:
        """Spawn the build worker (in the background: the service answers meanwhile) and queue
        the reports of sessions an earlier run of this station left running or unreported."""
        if self._parts is not None:
            return
        history = self.controller.history
        if history is None:
            raise RuntimeError("the therapy service starts after the controller (its history)")
        ctx = TherapyContext(self.controller, history, self.controller.data_dir)
        exercises, reports = Exercises(ctx), Reports(ctx)
        sessions = Sessions(ctx, exercises, reports)
        self._parts = _Parts(Patients(ctx), exercises, sessions, reports, Pages(ctx))
        threading.Thread(target=self._warm_worker, name="icpg-exercise-worker", daemon=True).start()
        sessions.take_up_left()

    def _warm_worker(self) -> None:
        from motions.exercises import start_worker

        try:
            start_worker((self.controller.robot.name,))
        except Exception as exc:  # noqa: BLE001 - a build starts a new worker when needed
            log.warning("therapy: the exercise build worker did not start: %s", exc)

    def stop(self) -> None:
        """Stop a running session's recorder (the session is reported at the next start), the
        report thread (a report being made finishes) and the build worker."""
        from motions.exercises import shutdown_worker

        if self._parts is not None:
            self._parts.sessions.stop()
            self._parts.reports.stop()
        try:
            shutdown_worker()
        except Exception:  # noqa: BLE001
            log.exception("therapy: the build worker did not stop cleanly")

    def _ready(self) -> _Parts:
        if self._parts is None:
            raise not_started()
        return self._parts

    # ---------------------------------------------------------------- patients
    def list_patients(self) -> list[PatientView]:
        return self._ready().patients.list_all()

    def get_patient(self, patient_id: int) -> PatientView:
        return self._ready().patients.get(patient_id)

    def patient_exercises(self, patient_id: int) -> list[SavedExercise]:
        """The exercises saved to a patient, with their form (`spec`) and designed path."""
        return self._ready().patients.exercises(patient_id)

    def create_patient(self, code: str, notes: str, limits: LimitsLike | None, *,
                       reach: Reach | None = None, client: str) -> PatientView:
        """A new patient with their joint `limits`, or those derived from their `reach`."""
        return self._ready().patients.create(code, notes, limits, reach=reach, client=client)

    def update_patient(self, patient_id: int, *, code: str | None, notes: str | None,
                       limits: LimitsLike | None, reach: Reach | None = None,
                       drop_reach: bool = False, client: str) -> PatientView:
        """Change what is given (a new `reach` derives new limits unless `limits` are given
        too; `drop_reach` forgets the reach); new limits of the patient whose session runs
        apply at once."""
        return self._ready().patients.update(patient_id, code=code, notes=notes, limits=limits,
                                             reach=reach, drop_reach=drop_reach, client=client)

    def delete_patient(self, patient_id: int, *, client: str) -> PatientDeleted:
        """Delete a patient with their exercises, sessions and files (409 while theirs runs)."""
        return self._ready().patients.delete(patient_id, client=client)

    # ---------------------------------------------------------------- exercises
    def build_exercise(self, patient_id: int, spec: Exercise, *, client: str,
                       preview: bool = False) -> ExerciseBuilt:
        """Build `spec` against the patient's limits, add it to the motions and save it to the
        patient (`preview`: build and answer only)."""
        return self._ready().exercises.build(patient_id, spec, client=client, preview=preview)

    # ---------------------------------------------------------------- sessions
    def list_sessions(self, patient_id: int | None = None) -> list[SessionView]:
        return self._ready().sessions.list_all(patient_id)

    def get_session(self, session_id: int) -> SessionView:
        return self._ready().sessions.get(session_id)

    def start_session(self, patient_id: int, *, goal: str | None = None,
                      client: str) -> SessionStarted:
        """Make the patient's limits the bounds, add their saved exercises, start recording;
        `goal`: the session's goal (one line, `server.therapy.goal`), None for none."""
        return self._ready().sessions.start(patient_id, goal=goal, client=client)

    def set_session_goal(self, session_id: int, goal: str | None, *,
                         client: str) -> SessionView:
        """Change a session's goal (None: none), running or ended; its report shows it."""
        return self._ready().sessions.set_goal(session_id, goal, client=client)

    def end_session(self, session_id: int, *, client: str) -> SessionView:
        """Restore the robot's limits, stop the recorder, queue the report."""
        return self._ready().sessions.end(session_id, client=client)

    def run_sets(self, session_id: int, sets: Sequence[ExerciseSet], *, rest_s: float = 0.0,
                 client: str) -> JSONObject:
        """Play a program of sets in the running session (the controller's `ProgramResult`
        with the session's id)."""
        return self._ready().sessions.run_sets(session_id, sets, rest_s=rest_s, client=client)

    # ---------------------------------------------------------------- reports
    def report_html(self, session_id: int, *, inline: bool = False) -> tuple[int, str]:
        """(HTTP status, page) of the session's report: 200, or 202 while it is being made."""
        return self._ready().pages.report_html(session_id, inline=inline)

    def session_figure(self, session_id: int, name: str) -> Path:
        return self._ready().pages.session_figure(session_id, name)

    def recording_file(self, session_id: int) -> tuple[Path, int]:
        """The session's CSV file and its size now (bytes)."""
        return self._ready().pages.recording_file(session_id)

    def patient_report(self, patient_id: int, *, inline: bool = False) -> str:
        """A patient's page: their reported sessions' measures over time."""
        return self._ready().pages.patient_report(patient_id, inline=inline)

    def patient_figure(self, patient_id: int, name: str) -> Path:
        return self._ready().pages.patient_figure(patient_id, name)


__all__ = ["TherapyService", "not_started"]
