"""The therapy service: patients, live-designed exercises, sessions and their reports, wired to
the controller. One per app (`install`); the REST routes (`server.routes.therapy`) call it.

- Patients (`server.storage.therapy.PatientStore`): a pseudonymous code, free notes, and the
  patient's joint limits (rad, rad/s), checked here against the robot's.
- Exercises: a form (`motions.exercises.parse_exercise`) built against the patient's limits in
  the build worker process (`motions.exercises.build_in_worker`; the calling route runs in a
  thread of the server's pool, never on the event loop), added to the motions every client can
  play (`Controller.add_motion`) and saved to the patient, so that a session started after a
  restart adds them again.
- Sessions: starting one makes the patient's limits the bounds (`Controller.set_limits`) and
  starts a `SessionRecorder` thread that drains the runtime's recording ring
  (`controller.recording.rows_since`, at ICPG_RECORD_RATE Hz) into the session's CSV file;
  ending it restores the robot's limits (`Controller.reset_limits`), stops the recorder and
  queues the report, generated in a worker thread (`server.therapy.report`).

Files live in the data folder beside the SQLite history (or the user's data folder when the
history is a database server): `therapy/session-<id>/recording.csv`, `report.html` and
`figures/*.png`; `therapy/patient-<id>/trend.png`.

Every refusal is a `server.validation.CommandError` (the app answers it) and is recorded in
the history like the controller's own.
"""

from __future__ import annotations

import base64
import html
import logging
import re
import shutil
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.storage import Event, StorageError
from server.therapy.recovery import Checkpointer
from server.storage.therapy import (Conflict, ExerciseRecord, PatientRecord, PatientStore,
                                    SessionRecord, SessionStore)
from server.validation import MIN_RANGE, MIN_SPEED_LIMIT, CommandError

log = logging.getLogger(__name__)

#: seconds between two drains of the recording ring (capped at a quarter of the ring's length)
POLL_S = 0.5
#: longest wait for one exercise build in the worker, s
BUILD_TIMEOUT_S = 120.0
#: session states
RUNNING, REPORTING, REPORTED, FAILED = "running", "reporting", "reported", "failed"
_FIGURE_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,80}\.png$")


# ==================================================================== the recorder
class SessionRecorder:
    """Drains `recording` (a `server.runtime.reader.SharedRecording`) from `cursor` into the
    CSV file `path` (header row first), every `poll_s` s, in its own thread, until `stop()`.

    rows: samples written; lost: samples the ring overwrote before they were read (0 when the
    thread keeps up, which it does when poll_s is below the ring's length)."""

    def __init__(self, recording: Any, path: Path, cursor: int, poll_s: float, *,
                 append: bool = False) -> None:
        self.recording = recording
        self.path = path
        self.cursor = int(cursor)
        self.poll_s = float(poll_s)
        self.rows = 0
        self.lost = 0
        self._stop = threading.Event()
        self._drain_lock = threading.Lock()
        path.parent.mkdir(parents=True, exist_ok=True)
        if append and path.exists():
            # a session continued after a crash: its rows so far count, new ones follow
            self.rows = count_rows(path)
            self._file = open(path, "a", encoding="utf-8", newline="")
        else:
            self._file = open(path, "w", encoding="utf-8", newline="")
            self._file.write(",".join(recording.header()) + "\n")
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name=f"icpg-recorder-{path.parent.name}",
                                        daemon=True)
        self._thread.start()

    def drain(self) -> None:
        """Write every row recorded so far (from this thread or another: the recovery point's
        writer calls it before it saves a point)."""
        with self._drain_lock:
            if self._file.closed:
                return
            rows, self.cursor, lost = self.recording.rows_since(self.cursor)
            self.lost += int(lost)
            if len(rows):
                self._file.write(self.recording.format_rows(rows))
                self._file.flush()
                self.rows += len(rows)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.drain()
            except Exception:  # noqa: BLE001 - keep recording; the log says what failed
                log.exception("session recorder: a drain failed")

    def stop(self) -> None:
        """Stop the thread, write what is left, close the file. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(5.0)
        try:
            self.drain()
        finally:
            with self._drain_lock:
                self._file.close()


def count_rows(path: Path) -> int:
    """Data rows of a recording file (lines after the header; a torn last line is not one)."""
    rows = 0
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            rows += chunk.count(b"\n")
    return max(0, rows - 1)


@dataclass
class _Active:
    session_id: int
    patient_id: int
    recorder: SessionRecorder
    checkpointer: Checkpointer


# ==================================================================== checks
def check_limits(limits: Any, robot_limits: Any, joint_names: list[str]) -> dict[str, list[float]]:
    """A patient's {"lower", "upper", "max_velocity"} (n numbers each, rad and rad/s) checked
    against the robot's: inside the robot's range and at least MIN_RANGE rad wide,
    MIN_SPEED_LIMIT <= max_velocity <= the robot's (finite: pydantic refuses inf and NaN). Raises CommandError 422 naming the field (`key`) and the joint."""
    n = robot_limits.n
    out: dict[str, list[float]] = {}
    for key in ("lower", "upper", "max_velocity"):
        values = getattr(limits, key)
        if len(values) != n:
            raise CommandError(422, f"limits.{key} must list {n} numbers (one per joint: "
                                    f"{', '.join(joint_names)}), got {len(values)}",
                               {"key": f"limits.{key}"})
        out[key] = [float(v) for v in values]
    for j in range(n):
        joint = joint_names[j]
        lo, hi, v = out["lower"][j], out["upper"][j], out["max_velocity"][j]
        rlo, rhi, rv = (float(robot_limits.lower[j]), float(robot_limits.upper[j]),
                        float(robot_limits.max_velocity[j]))
        if lo < rlo:
            raise CommandError(422, f"limits.lower of joint {j + 1} ({joint}) is {lo:g} rad, "
                                    f"below the robot's {rlo:g} rad",
                               {"key": "limits.lower", "joint": joint, "joint_index": j})
        if hi > rhi:
            raise CommandError(422, f"limits.upper of joint {j + 1} ({joint}) is {hi:g} rad, "
                                    f"above the robot's {rhi:g} rad",
                               {"key": "limits.upper", "joint": joint, "joint_index": j})
        if not lo < hi:
            raise CommandError(422, f"limits of joint {j + 1} ({joint}): lower {lo:g} rad must "
                                    f"be below upper {hi:g} rad",
                               {"key": "limits.lower", "joint": joint, "joint_index": j})
        if not MIN_SPEED_LIMIT <= v <= rv:
            raise CommandError(422, f"limits.max_velocity of joint {j + 1} ({joint}) must be in "
                                    f"[{MIN_SPEED_LIMIT:g}, {rv:g}] rad/s (the robot's at most), "
                                    f"got {v:g}",
                               {"key": "limits.max_velocity", "joint": joint, "joint_index": j})
        if hi - lo < MIN_RANGE:
            raise CommandError(422, f"limits of joint {j + 1} ({joint}): the range ({lo:g}, "
                                    f"{hi:g}) rad must be at least {MIN_RANGE:g} rad wide",
                               {"key": "limits.upper", "joint": joint, "joint_index": j})
    return out


def _joint_limits(limits: dict[str, list[float]]) -> Any:
    import cpg

    return cpg.JointLimits(np.asarray(limits["lower"], dtype=np.float64),
                           np.asarray(limits["upper"], dtype=np.float64),
                           np.asarray(limits["max_velocity"], dtype=np.float64))


def _one_line(exc: BaseException, limit: int = 500) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:limit]


# ==================================================================== the service
class TherapyService:
    """Patients, exercises, sessions and reports on top of a `Controller` (see the module doc).

    Build with `TherapyService(controller)`; `start()` at service start, after the controller's
    (binds the stores to its history, spawns the build worker in the background, resumes reports
    an earlier run left unfinished), `stop()` at
    shutdown (stops a running session's recorder; its report is made at the next start)."""

    def __init__(self, controller: Any, data_dir: Path | None = None) -> None:
        self.controller = controller
        # bound at start(): the controller opens its history when it launches the runtime
        self.patients: PatientStore = None  # type: ignore[assignment]
        self.sessions: SessionStore = None  # type: ignore[assignment]
        self._data_dir = data_dir
        self.data_dir = Path(data_dir) if data_dir is not None else Path()
        self._lock = threading.RLock()
        self._trend_lock = threading.Lock()
        self._active: _Active | None = None
        self._reports: ThreadPoolExecutor | None = None
        self._report_robot: Any = None
        self._started = False

    # ---------------------------------------------------------------- lifecycle
    @property
    def started(self) -> bool:
        return self._started

    def start(self) -> None:
        """Spawn the build worker (in the background: the service answers meanwhile) and queue
        the reports of sessions an earlier run of this station left running or unreported."""
        if self._started:
            return
        history = self.controller.history
        if history is None:
            raise RuntimeError("the therapy service starts after the controller (its history)")
        self.patients = PatientStore(history)
        self.sessions = SessionStore(history)
        if self._data_dir is None:
            self.data_dir = self.controller.data_dir
        self._started = True
        self._reports = ThreadPoolExecutor(max_workers=1, thread_name_prefix="icpg-report")
        threading.Thread(target=self._warm_worker, name="icpg-exercise-worker", daemon=True).start()
        try:
            left = self.sessions.list(states=(RUNNING, REPORTING), station_only=True)
        except StorageError as exc:
            log.error("therapy: sessions not read at start: %s", exc)
            return
        recovered = self.controller.recovered
        for session in left:
            if recovered is not None and session.id == recovered.session \
                    and session.state == RUNNING:
                self._continue(session)
                continue
            if session.state == RUNNING:
                ended = self._file_time(session)
                rows = self._file_rows(session)
                self.sessions.update(session.id, state=REPORTING, ended=ended, rows=rows,
                                     error="the service stopped during the session")
            self._queue_report(session.id)

    def _continue(self, session: SessionRecord) -> None:
        """Take up again the session a crash interrupted (the controller restored its limits,
        exercises and program): record on into its file; Resume continues it."""
        c = self.controller
        poll = min(POLL_S, c.settings.record_seconds / 4)
        recorder = SessionRecorder(c.recording, self.data_dir / session.recording,
                                   0, poll, append=True)       # the new runtime's rows, all
        checkpointer = Checkpointer(c.data_dir, session.id, c, recorder)
        self._active = _Active(session.id, session.patient_id, recorder, checkpointer)
        self._record("session", "server", f"session {session.id} of patient "
                     f"{session.patient_id} continued after a restart ({recorder.rows} rows "
                     "recorded before it); the arm is still until Resume",
                     {"session": session.id})

    def _file_rows(self, session: SessionRecord) -> int:
        try:
            return count_rows(self.data_dir / session.recording) if session.recording else 0
        except OSError:
            return session.rows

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

        with self._lock:
            active, self._active = self._active, None
        if active is not None:
            try:
                active.checkpointer.stop(keep=True)     # the next start continues the session
                active.recorder.stop()
                self.sessions.update(active.session_id, rows=active.recorder.rows,
                                     lost=active.recorder.lost)
            except Exception:  # noqa: BLE001
                log.exception("therapy: the running session's recording did not close cleanly")
        if self._reports is not None:
            self._reports.shutdown(wait=False, cancel_futures=True)
        try:
            shutdown_worker()
        except Exception:  # noqa: BLE001
            log.exception("therapy: the build worker did not stop cleanly")

    # ---------------------------------------------------------------- records and refusals
    def _record(self, kind: str, client: str, message: str, request: dict[str, Any]) -> None:
        # as before: in the history; the console's feed hears of sessions through its panel
        self.controller.note(kind, client=client, message=message, request=request,
                             tell_listeners=False)

    def _refuse(self, kind: str, client: str, exc: CommandError,
                request: dict[str, Any] | None = None) -> CommandError:
        self.controller.refuse(kind, client=client, status_code=exc.status_code,
                               message=exc.message, request=request or {})
        return exc

    @staticmethod
    def _storage(exc: StorageError) -> CommandError:
        return CommandError(503, f"not done: {exc}", {"storage": "unavailable"})

    # ---------------------------------------------------------------- patients
    def patient_dict(self, p: PatientRecord, exercises: list[ExerciseRecord] | None = None) -> dict:
        """A patient as the API answers it."""
        if exercises is None:
            exercises = self.patients.exercises(p.id)
        active = self._active
        return {"id": p.id, "code": p.code, "notes": p.notes, "limits": p.limits,
                "last_exercise": p.last_exercise or None, "station": p.station,
                "created": p.created, "updated": p.updated,
                "session": active.session_id if active and active.patient_id == p.id else None,
                "exercises": [self._exercise_brief(e) for e in exercises]}

    @staticmethod
    def _exercise_brief(e: ExerciseRecord) -> dict:
        return {"name": e.name, "description": e.description, "shape": e.spec.get("shape"),
                "period": e.spec.get("period"), "t_min": e.t_min, "fit_error_mm": e.fit_error_mm}

    def _patient(self, patient_id: int) -> PatientRecord:
        try:
            p = self.patients.get(patient_id)
        except StorageError as exc:
            raise self._storage(exc) from None
        if p is None:
            raise CommandError(404, f"no patient with id {patient_id}", {"key": "id"})
        return p

    def _check_limits(self, limits: Any) -> dict[str, list[float]]:
        c = self.controller
        return check_limits(limits, c.robot_limits, list(c.robot.joint_names))

    def list_patients(self) -> list[dict]:
        try:
            exercises = self.patients.exercises()
            return [self.patient_dict(p, [e for e in exercises if e.patient_id == p.id])
                    for p in self.patients.list()]
        except StorageError as exc:
            raise self._storage(exc) from None

    def get_patient(self, patient_id: int) -> dict:
        p = self._patient(patient_id)
        try:
            return self.patient_dict(p)
        except StorageError as exc:
            raise self._storage(exc) from None

    def patient_exercises(self, patient_id: int) -> list[dict]:
        """The exercises saved to a patient, with their form (`spec`) and designed path."""
        self._patient(patient_id)
        try:
            return [self._exercise_brief(e) | {"spec": e.spec, "path": e.path,
                                               "playable": e.name in self.controller.motions}
                    for e in self.patients.exercises(patient_id)]
        except StorageError as exc:
            raise self._storage(exc) from None

    def create_patient(self, code: str, notes: str, limits: Any, *, client: str) -> dict:
        request = {"code": code}
        try:
            checked = self._check_limits(limits)
            pid = self.patients.create(code=code, notes=notes, limits=checked)
        except CommandError as exc:
            raise self._refuse("patient", client, exc, request) from None
        except Conflict as exc:
            raise self._refuse("patient", client, CommandError(409, str(exc), {"key": "code"}),
                               request) from None
        except StorageError as exc:
            raise self._storage(exc) from None
        self._record("patient", client, f"patient {pid} ({code}) created", request | {"id": pid})
        return self.get_patient(pid)

    def update_patient(self, patient_id: int, *, code: str | None, notes: str | None,
                       limits: Any | None, client: str) -> dict:
        """Change what is given. New limits of the patient whose session runs apply at once
        (through `Controller.set_limits`: refused there, nothing is saved)."""
        request = {"id": patient_id, "fields": [k for k, v in (("code", code), ("notes", notes),
                                                                ("limits", limits)) if v is not None]}
        with self._lock:
            self._patient(patient_id)
            values: dict[str, Any] = {}
            try:
                if limits is not None:
                    values["limits"] = self._check_limits(limits)
            except CommandError as exc:
                raise self._refuse("patient", client, exc, request) from None
            if code is not None:
                values["code"] = code
            if notes is not None:
                values["notes"] = notes
            active = self._active
            if "limits" in values and active is not None and active.patient_id == patient_id:
                lim = values["limits"]
                self.controller.set_limits(lim["lower"], lim["upper"], lim["max_velocity"],
                                           client=client)
                self.sessions.update(active.session_id, limits=lim)
            try:
                if values:
                    self.patients.update(patient_id, **values)
            except Conflict as exc:
                raise self._refuse("patient", client, CommandError(409, str(exc), {"key": "code"}),
                                   request) from None
            except StorageError as exc:
                raise self._storage(exc) from None
        self._record("patient", client, f"patient {patient_id} updated", request)
        return self.get_patient(patient_id)

    def delete_patient(self, patient_id: int, *, client: str) -> dict:
        """Delete a patient, their saved exercises, sessions and session files (409 while
        their session runs). Motions already added stay playable until the service restarts."""
        with self._lock:
            self._patient(patient_id)
            active = self._active
            if active is not None and active.patient_id == patient_id:
                raise self._refuse("patient", client, CommandError(
                    409, f"session {active.session_id} of patient {patient_id} is running: end "
                         "it first", {"session": active.session_id}), {"id": patient_id})
            try:
                sessions = self.sessions.list(patient_id=patient_id)
                self.patients.delete(patient_id)
            except StorageError as exc:
                raise self._storage(exc) from None
        for s in sessions:
            shutil.rmtree(self._session_dir(s.id), ignore_errors=True)
        shutil.rmtree(self._patient_dir(patient_id), ignore_errors=True)
        self._record("patient", client, f"patient {patient_id} deleted with {len(sessions)} "
                                        "session(s)", {"id": patient_id})
        return {"id": patient_id, "deleted": True, "sessions_deleted": len(sessions)}

    # ---------------------------------------------------------------- exercises
    def build_exercise(self, patient_id: int, spec: Any, *, client: str,
                       preview: bool = False) -> dict:
        """Build `spec` (a parsed exercise form) against the patient's limits in the worker,
        add it to the motions and save it to the patient (`preview`: build and answer only,
        nothing added or saved). 422 naming the point, the joint and the limit when it cannot
        be done; 409 when the name is taken."""
        from motions.exercises import ExerciseRefused, build_in_worker, describe

        request = {"patient": patient_id, "name": spec.name, "shape": spec.shape,
                   "preview": preview}
        c = self.controller
        try:
            patient = self.patients.get(patient_id)
            if patient is None:
                raise CommandError(422, f"patient: no patient with id {patient_id}",
                                   {"key": "patient"})
            if not preview and (spec.name in c.motions
                                or self.patients.exercise_named(spec.name) is not None):
                raise CommandError(409, f"a motion named {spec.name!r} exists already; choose "
                                        "another name", {"key": "name"})
        except CommandError as exc:
            raise self._refuse("exercise", client, exc, request) from None
        except StorageError as exc:
            raise self._storage(exc) from None
        limits = _joint_limits(patient.limits)
        try:
            build = build_in_worker(spec, limits, timeout=BUILD_TIMEOUT_S)
        except ExerciseRefused as refusal:
            facts = refusal.to_dict()
            facts["key"] = "limits" if refusal.joint is not None else "exercise"
            raise self._refuse("exercise", client, CommandError(422, refusal.message, facts),
                               request) from None
        except (TimeoutError, BrokenProcessPool) as exc:
            raise CommandError(503, f"the exercise was not built: the build worker "
                                    f"{'took too long' if isinstance(exc, TimeoutError) else 'died'}"
                                    "; try again", {"worker": "unavailable"}) from None
        except Exception as exc:  # noqa: BLE001 - the pipeline failed on these values
            log.warning("therapy: exercise %r not built: %r", spec.name, exc)
            raise self._refuse("exercise", client, CommandError(
                422, f"exercise {spec.name!r} could not be built from these values "
                     f"({_one_line(exc, 200)}): change the size, centre or period",
                {"key": "exercise", "reason": "build_failed"}), request) from None
        description = describe(spec)
        path = np.asarray(build.path, dtype=np.float64).tolist()
        answer = {"name": spec.name, "patient": patient_id, "description": description,
                  "t_min": float(build.t_min), "t_min_robot": float(build.t_min_robot),
                  "fit_error_mm": float(build.fit_error_mm), "period": float(spec.period),
                  "harmonics": int(build.harmonics), "path": path}
        if preview:
            return answer
        c.add_motion(build.motion, description=description, client=client, owner=patient_id)
        try:
            self.patients.add_exercise(
                patient_id, name=spec.name, description=description,
                spec=spec.model_dump(mode="json"), record=build.library_record(), path=path,
                t_min=build.t_min, fit_error_mm=build.fit_error_mm)
        except Conflict as exc:
            raise CommandError(409, str(exc), {"key": "name"}) from None
        except StorageError as exc:
            raise CommandError(503, f"the exercise {spec.name!r} can be played now but was not "
                                    f"saved to the patient: {exc}", {"storage": "unavailable"}) from None
        self._record("exercise", client, f"exercise {spec.name!r} built for patient "
                                         f"{patient_id}: {description}", request)
        return answer

    def _readd_exercises(self, patient_id: int, client: str) -> list[dict]:
        """Add the patient's saved exercises the controller does not have (after a restart);
        returns the ones that could not be added, with the reason."""
        from motions.library import entry_from_record

        skipped = []
        for e in self.patients.exercises(patient_id):
            if e.name in self.controller.motions:
                continue
            try:
                entry = entry_from_record(e.record, source=f"saved exercise {e.name!r}")
                self.controller.add_motion(entry.motion, description=e.description,
                                           client=client, owner=patient_id)
            except (CommandError, ValueError) as exc:
                reason = exc.message if isinstance(exc, CommandError) else str(exc)
                log.warning("therapy: saved exercise %r not added: %s", e.name, reason)
                skipped.append({"name": e.name, "reason": reason})
        return skipped

    # ---------------------------------------------------------------- sessions
    def _session_dir(self, session_id: int) -> Path:
        return self.data_dir / f"session-{session_id}"

    def _patient_dir(self, patient_id: int) -> Path:
        return self.data_dir / f"patient-{patient_id}"

    def _file_time(self, session: SessionRecord) -> float:
        try:
            return (self.data_dir / session.recording).stat().st_mtime
        except OSError:
            return session.started

    def session_dict(self, s: SessionRecord) -> dict:
        """A session as the API answers it."""
        base = f"/api/sessions/{s.id}"
        metrics = s.metrics or {}
        return {"id": s.id, "patient": s.patient_id, "station": s.station, "state": s.state,
                "started": s.started, "ended": s.ended, "limits": s.limits, "rows": s.rows,
                "lost": s.lost, "error": s.error, "summary": s.summary,
                "exercises": metrics.get("exercises", []),
                "report_url": f"{base}/report", "recording_url": f"{base}/recording.csv"}

    def _session(self, session_id: int) -> SessionRecord:
        try:
            s = self.sessions.get(session_id)
        except StorageError as exc:
            raise self._storage(exc) from None
        if s is None:
            raise CommandError(404, f"no session with id {session_id}", {"key": "id"})
        return s

    def get_session(self, session_id: int) -> dict:
        s = self._session(session_id)
        out = self.session_dict(s)
        active = self._active
        if active is not None and active.session_id == s.id:
            out["rows"], out["lost"] = active.recorder.rows, active.recorder.lost
        return out

    def list_sessions(self, patient_id: int | None = None) -> list[dict]:
        try:
            return [self.session_dict(s) for s in self.sessions.list(patient_id=patient_id)]
        except StorageError as exc:
            raise self._storage(exc) from None

    def start_session(self, patient_id: int, *, client: str) -> dict:
        """Make the patient's limits the bounds, add their saved exercises, start recording."""
        request = {"patient": patient_id}
        c = self.controller
        with self._lock:
            try:
                patient = self.patients.get(patient_id)
                if patient is None:
                    raise CommandError(422, f"patient: no patient with id {patient_id}",
                                       {"key": "patient"})
                if self._active is not None:
                    raise CommandError(409, f"session {self._active.session_id} is running: end "
                                            "it first (one session at a time)",
                                       {"session": self._active.session_id})
                if c.recording is None:
                    raise CommandError(503, "the runtime has not started: no recording yet",
                                       {"runtime": "down"})
            except CommandError as exc:
                raise self._refuse("session", client, exc, request) from None
            except StorageError as exc:
                raise self._storage(exc) from None
            lim = patient.limits
            c.set_limits(lim["lower"], lim["upper"], lim["max_velocity"], client=client)
            c.patient = patient_id              # on the station: their exercises may play
            cursor = c.recording.count()        # from the hold that brings the arm inside
            started = time.time()
            try:
                skipped = self._readd_exercises(patient_id, client)
                session_id = self.sessions.create(patient_id, limits=lim, started=started)
                relative = f"session-{session_id}/recording.csv"
                self.sessions.update(session_id, recording=relative)
                poll = min(POLL_S, c.settings.record_seconds / 4)
                recorder = SessionRecorder(c.recording, self.data_dir / relative, cursor, poll)
            except (StorageError, OSError) as exc:
                c.patient = None
                try:
                    c.reset_limits(client=client)
                except CommandError:
                    log.exception("therapy: limits not reset after a failed session start")
                raise CommandError(503, f"the session was not started: {_one_line(exc)}",
                                   {"storage": "unavailable"}) from None
            checkpointer = Checkpointer(c.data_dir, session_id, c, recorder)
            self._active = _Active(session_id, patient_id, recorder, checkpointer)
        self._record("session", client, f"session {session_id} of patient {patient_id} started",
                     request | {"session": session_id})
        return self.get_session(session_id) | {"exercises_skipped": skipped}

    def end_session(self, session_id: int, *, client: str) -> dict:
        """Restore the robot's limits, stop the recorder, queue the report (409 when the
        session is not the one running; a failed limits reset leaves it running)."""
        request = {"session": session_id}
        with self._lock:
            active = self._running(session_id, "session", client, request)
            self.controller.reset_limits(client=client)
            self.controller.patient = None
            self._active = None
            active.checkpointer.stop()
            active.recorder.stop()
            try:
                self.sessions.update(session_id, state=REPORTING, ended=time.time(),
                                     rows=active.recorder.rows, lost=active.recorder.lost)
            except StorageError as exc:
                raise self._storage(exc) from None
        self._record("session", client, f"session {session_id} ended", request)
        self._queue_report(session_id)
        return self.get_session(session_id)

    def run_sets(self, session_id: int, sets: list[Any], *, rest_s: float = 0.0,
                 client: str) -> dict:
        """Play a program of sets (`server.records.ExerciseSet`: exercise, period, repetitions
        or minutes) in the running session `session_id`, with `rest_s` s of rest between sets
        (`Controller.start_sets`; 409 when the session is not the one running)."""
        request = {"session": session_id}
        with self._lock:
            self._running(session_id, "program", client, request)
        result = self.controller.start_sets(list(sets), rest_s=rest_s, client=client)
        return result | {"session": session_id}

    def _running(self, session_id: int, kind: str, client: str, request: dict) -> _Active:
        """The running session `session_id` (lock held): 404 when there is none with that id,
        409 (recorded as a refusal of `kind`) when it is not the one running."""
        s = self._session(session_id)
        active = self._active
        if active is None or active.session_id != session_id:
            raise self._refuse(kind, client, CommandError(
                409, f"session {session_id} is not running (state {s.state})",
                {"state": s.state}), request)
        return active

    # ---------------------------------------------------------------- reports
    def _queue_report(self, session_id: int) -> None:
        if self._reports is None:
            return
        try:
            self._reports.submit(self._make_report, session_id)
        except RuntimeError:       # shutting down: the next start makes it
            pass

    def _robot_for_reports(self) -> Any:
        # its own model and data: Pinocchio's Data must not be shared between threads
        if self._report_robot is None:
            from motions.robots import load_robot

            self._report_robot = load_robot(self.controller.robot.name)
        return self._report_robot

    def _segments(self, rec: Any) -> list[Any]:
        """The exercises of a recording: each run of samples of one periodic motion at one
        period (a set; holds, rests and postures left out), named in plain words, with the
        designed path when known."""
        from server.therapy.report import ExerciseSegment

        motion = rec.motion
        periodic = np.isfinite(rec.period)
        runs: list[tuple[int, int]] = []           # [k, j] of samples of one motion and period
        k, N = 0, len(rec)
        while k < N:
            j = k
            while j + 1 < N and motion[j + 1] == motion[k] and periodic[j + 1] == periodic[k] \
                    and (not periodic[k] or rec.period[j + 1] == rec.period[k]):
                j += 1
            runs.append((k, j))
            k = j + 1
        merged: list[tuple[int, int, int]] = []    # [k, j] and the interruptions inside
        for k, j in runs:
            if not periodic[k]:
                continue
            if merged:
                pk, pj, pn = merged[-1]
                # the same set, interrupted by a stop or a restart (only holds between, no
                # rest of the program): one exercise, its repetitions counted across the stop
                if motion[pk] == motion[k] and rec.period[pk] == rec.period[k] \
                        and all(m == "hold" for m in motion[pj + 1:k]):
                    merged[-1] = (pk, j, pn + 1)
                    continue
            merged.append((k, j, 0))
        segments = []
        for k, j, interruptions in merged:
            # from the sample before the first of the set: the phase the CPG travels while it
            # joins the motion counts, as the runtime counts a set's repetitions
            t0, t1 = float(rec.t[max(k - 1, 0)]), float(rec.t[j])
            if j > k and t1 > t0:
                period = float(np.median(rec.period[k:j + 1][periodic[k:j + 1]]))
                name, path = self._describe_motion(str(motion[k]), period)
                duration = t1 - t0
                segments.append(ExerciseSegment(name=name, t_start=t0, t_end=t1, desired_path=path,
                                                settle_s=min(period, 0.5 * duration),
                                                interruptions=interruptions))
        return segments

    def _describe_motion(self, name: str, period: float) -> tuple[str, np.ndarray | None]:
        saved = self.patients.exercise_named(name)
        if saved is not None and saved.path:
            return f"{name}: {saved.description}", np.asarray(saved.path, dtype=np.float64)
        library = self.controller.library
        if name in library:
            entry = library.get(name)
            try:
                return f"{name}: {entry.description}", entry.task_path(period)
            except Exception:  # noqa: BLE001 - the reference is the target then
                return f"{name}: {entry.description}", None
        return name, None

    def _make_report(self, session_id: int) -> None:
        """Report thread: measures, figures and the HTML page of a session."""
        from server.therapy.report import read_recording, render_session_report

        try:
            s = self.sessions.get(session_id)
            if s is None:
                return
            patient = self.patients.get(s.patient_id)
            folder = self._session_dir(session_id)
            rec = read_recording(self.data_dir / s.recording)
            if len(rec) < 2:
                raise ValueError(f"the session recorded {len(rec)} sample(s); a report needs 2")
            robot = self._robot_for_reports()
            label = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(s.started))
            report = render_session_report(
                rec, self._segments(rec), _joint_limits(s.limits), robot, str(folder / "figures"),
                title=f"Session {session_id}", patient=patient.code if patient else "",
                label=label, csv_href="recording.csv", img_prefix="figures/",
                robot_limits=robot.limits, events=self._session_events(s), started=s.started)
            (folder / "report.html").write_text(report.html, encoding="utf-8")
            self.sessions.update(session_id, state=REPORTED, metrics=report.metrics.to_dict(),
                                 summary=report.metrics.summary().to_dict())
        except Exception as exc:  # noqa: BLE001 - the session says why it has no report
            log.warning("therapy: no report for session %d: %s", session_id, _one_line(exc))
            try:
                self.sessions.update(session_id, state=FAILED, error=_one_line(exc))
            except StorageError:
                log.exception("therapy: session %d not marked failed", session_id)

    def _session_events(self, s: SessionRecord) -> list[Any]:
        """The history between the session's start and end (commands, refusals, faults)."""
        from server.therapy.report import SessionEvent

        end = s.ended if s.ended is not None else time.time()
        try:
            items = self.controller.history.between(s.started - 1.0, end + 1.0)
        except StorageError as exc:
            log.warning("therapy: session %d report without its history: %s", s.id, exc)
            return []
        return [SessionEvent(ts=i["ts"], kind=i["kind"], accepted=i["accepted"],
                             client=i["client"], message=i["message"]) for i in items]

    def wait_report(self, session_id: int, timeout: float) -> str:
        """Wait (at most `timeout` s) until the session's report is made or failed; its state."""
        deadline = time.monotonic() + timeout
        while True:
            state = self._session(session_id).state
            if state not in (RUNNING, REPORTING) or time.monotonic() >= deadline:
                return state
            time.sleep(0.2)

    def report_html(self, session_id: int, *, inline: bool = False) -> tuple[int, str]:
        """(HTTP status, page): 200 and the report; 202 and a page that reloads itself while
        it is being made. 409 while the session runs or when the report failed."""
        s = self._session(session_id)
        if s.state == RUNNING:
            raise CommandError(409, f"session {session_id} is still running: end it first",
                               {"state": s.state})
        if s.state == FAILED:
            raise CommandError(409, f"session {session_id} has no report: {s.error}",
                               {"state": s.state})
        if s.state == REPORTING:
            return 202, ('<!doctype html><html lang="en"><head><meta charset="utf-8">'
                         '<meta http-equiv="refresh" content="2"><title>Report being made</title>'
                         f"</head><body><p>The report of session {session_id} is being made; "
                         "this page reloads by itself.</p></body></html>")
        try:
            page = (self._session_dir(session_id) / "report.html").read_text(encoding="utf-8")
        except OSError as exc:
            raise CommandError(409, f"session {session_id}: the report file is missing "
                                    f"({exc.strerror})", {"state": s.state}) from None
        if inline:
            page = self._inline_figures(page, self._session_dir(session_id) / "figures")
        return 200, page

    @staticmethod
    def _inline_figures(page: str, folder: Path) -> str:
        """The page with each `figures/NAME.png` image embedded as a data: URI (one response
        for a client that sends the token in a header, which <img> requests cannot)."""
        def embed(match: re.Match) -> str:
            name = match.group(1)
            try:
                data = (folder / name).read_bytes() if _FIGURE_NAME.match(name) else None
            except OSError:
                data = None
            if data is None:
                return match.group(0)
            return 'src="data:image/png;base64,' + base64.b64encode(data).decode("ascii") + '"'
        return re.sub(r'src="figures/([^"]+)"', embed, page)

    def session_figure(self, session_id: int, name: str) -> Path:
        self._session(session_id)
        return self._figure(self._session_dir(session_id) / "figures", name)

    @staticmethod
    def _figure(folder: Path, name: str) -> Path:
        path = folder / name
        if not _FIGURE_NAME.match(name) or not path.is_file():
            raise CommandError(404, f"no figure {name[:80]!r}", {"key": "file"})
        return path

    def recording_file(self, session_id: int) -> tuple[Path, int]:
        """The session's CSV file and its size now (bytes; a running session's grows)."""
        s = self._session(session_id)
        path = self.data_dir / s.recording
        try:
            return path, path.stat().st_size
        except OSError:
            raise CommandError(404, f"session {session_id} has no recording file",
                               {"key": "id"}) from None

    def patient_report(self, patient_id: int, *, inline: bool = False) -> str:
        """A patient's page: their reported sessions' measures over time (one panel each)."""
        from server.therapy.report import SessionSummary, render_patient_trend

        p = self._patient(patient_id)
        try:
            done = [s for s in self.sessions.list(patient_id=patient_id) if s.summary]
        except StorageError as exc:
            raise self._storage(exc) from None
        if not done:
            return ('<!doctype html><html lang="en"><head><meta charset="utf-8"><title>Patient '
                    f"{html.escape(p.code)}</title></head><body><h1>Patient {html.escape(p.code)}"
                    "</h1><p>No session report yet: the trend appears once a session has "
                    "ended and its report is made.</p></body></html>")
        summaries = [SessionSummary.from_dict(s.summary) for s in done]
        links = [f"../../sessions/{s.id}/report" for s in done]
        with self._trend_lock:
            trend = render_patient_trend(summaries, str(self._patient_dir(patient_id) / "figures"),
                                         patient=p.code, report_links=links, img_prefix="figures/",
                                         file_name="trend.png")
        page = trend.html
        if inline:
            page = self._inline_figures(page, self._patient_dir(patient_id) / "figures")
        return page

    def patient_figure(self, patient_id: int, name: str) -> Path:
        self._patient(patient_id)
        return self._figure(self._patient_dir(patient_id) / "figures", name)


def install(app: Any, controller: Any) -> TherapyService:
    """Give `app` a TherapyService (`app.state.therapy`) started and stopped with the app's
    lifespan (around whatever lifespan it had)."""
    import contextlib

    from starlette.concurrency import run_in_threadpool

    service = TherapyService(controller)
    app.state.therapy = service
    previous = app.router.lifespan_context

    @contextlib.asynccontextmanager
    async def lifespan(the_app: Any):
        async with previous(the_app) as state:
            try:
                await run_in_threadpool(service.start)
            except Exception:  # noqa: BLE001 - the rest of the service runs; therapy says 503
                log.exception("therapy: the service did not start; its calls answer 503")
            try:
                yield state
            finally:
                await run_in_threadpool(service.stop)

    app.router.lifespan_context = lifespan
    return service


__all__ = ["SessionRecorder", "TherapyService", "check_limits", "install"]

