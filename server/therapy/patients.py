"""Patients: create, read, change and delete them (`server.storage.therapy.PatientStore`).

A patient is a pseudonymous code, free notes and their joint limits (rad, rad/s), checked here
against the robot's (`server.limits.check_limits`). New limits of the patient whose
session runs apply at once (`Controller.set_limits`). Every refusal is a CommandError recorded
in the history; a database failure is the StorageError the app answers with 503.
"""

from __future__ import annotations

import shutil

from server.storage.therapy import Conflict, ExerciseRecord, PatientRecord
from server.therapy.context import RequestBody, TherapyContext
from server.limits import LimitsLike, check_limits_of
from server.therapy.views import (PatientDeleted, PatientView, SavedExercise, exercise_brief,
                                  patient_view)
from server.validation import CommandError


class Patients:
    """The patient records of the therapy service (see the module doc)."""

    def __init__(self, ctx: TherapyContext) -> None:
        self.ctx = ctx

    def view(self, p: PatientRecord, exercises: list[ExerciseRecord] | None = None) -> PatientView:
        """A patient as the API answers it (their saved exercises read unless given)."""
        if exercises is None:
            exercises = self.ctx.patients.exercises(p.id)
        return patient_view(p, exercises, self.ctx.running_session_of(p.id))

    def _check_limits(self, limits: LimitsLike) -> dict[str, list[float]]:
        """`limits` checked (`server.limits`), as the patient's record keeps them."""
        c = self.ctx.controller
        return check_limits_of(limits, c.robot_limits, c.robot.joint_names).to_dict()

    def list_all(self) -> list[PatientView]:
        exercises = self.ctx.patients.exercises()
        return [self.view(p, [e for e in exercises if e.patient_id == p.id])
                for p in self.ctx.patients.list()]

    def get(self, patient_id: int) -> PatientView:
        return self.view(self.ctx.patient(patient_id))

    def exercises(self, patient_id: int) -> list[SavedExercise]:
        """The exercises saved to a patient, with their form (`spec`) and designed path."""
        self.ctx.patient(patient_id)
        motions = self.ctx.controller.motions
        return [{**exercise_brief(e), "spec": e.spec, "path": e.path, "playable": e.name in motions}
                for e in self.ctx.patients.exercises(patient_id)]

    def create(self, code: str, notes: str, limits: LimitsLike, *, client: str) -> PatientView:
        request: RequestBody = {"code": code}
        try:
            checked = self._check_limits(limits)
            pid = self.ctx.patients.create(code=code, notes=notes, limits=checked)
        except CommandError as exc:
            raise self.ctx.refuse("patient", client, exc, request) from None
        except Conflict as exc:
            raise self.ctx.refuse("patient", client, CommandError(409, str(exc), {"key": "code"}),
                                  request) from None
        self.ctx.record("patient", client, f"patient {pid} ({code}) created", request | {"id": pid})
        return self.get(pid)

    def update(self, patient_id: int, *, code: str | None, notes: str | None,
               limits: LimitsLike | None, client: str) -> PatientView:
        """Change what is given. New limits of the patient whose session runs apply at once
        (through `Controller.set_limits`: refused there, nothing is saved)."""
        ctx = self.ctx
        request: RequestBody = {"id": patient_id, "fields": [
            k for k, v in (("code", code), ("notes", notes), ("limits", limits)) if v is not None]}
        with ctx.lock:
            ctx.patient(patient_id)
            checked: dict[str, list[float]] | None = None      # as the record keeps them
            try:
                if limits is not None:
                    checked = self._check_limits(limits)
            except CommandError as exc:
                raise ctx.refuse("patient", client, exc, request) from None
            values = {k: v for k, v in (("limits", checked), ("code", code), ("notes", notes))
                      if v is not None}
            active = ctx.active
            if checked is not None and active is not None and active.patient_id == patient_id:
                ctx.controller.set_limits(checked["lower"], checked["upper"],
                                          checked["max_velocity"], client=client)
                ctx.sessions.update(active.session_id, limits=checked)
            try:
                if values:
                    ctx.patients.update(patient_id, **values)
            except Conflict as exc:
                raise ctx.refuse("patient", client, CommandError(409, str(exc), {"key": "code"}),
                                 request) from None
        ctx.record("patient", client, f"patient {patient_id} updated", request)
        return self.get(patient_id)

    def delete(self, patient_id: int, *, client: str) -> PatientDeleted:
        """Delete a patient, their saved exercises, sessions and session files (409 while
        their session runs). Motions already added stay playable until the service restarts."""
        ctx = self.ctx
        with ctx.lock:
            ctx.patient(patient_id)
            running = ctx.running_session_of(patient_id)
            if running is not None:
                raise ctx.refuse("patient", client, CommandError(
                    409, f"session {running} of patient {patient_id} is running: end "
                         "it first", {"session": running}), {"id": patient_id})
            sessions = ctx.sessions.list(patient_id=patient_id)
            ctx.patients.delete(patient_id)
        for s in sessions:
            shutil.rmtree(ctx.session_dir(s.id), ignore_errors=True)
        shutil.rmtree(ctx.patient_dir(patient_id), ignore_errors=True)
        ctx.record("patient", client, f"patient {patient_id} deleted with {len(sessions)} "
                                      "session(s)", {"id": patient_id})
        return {"id": patient_id, "deleted": True, "sessions_deleted": len(sessions)}


__all__ = ["Patients"]
