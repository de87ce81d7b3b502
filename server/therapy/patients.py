"""Patients: create, read, change and delete them (`server.storage.therapy.PatientStore`).

A patient is a pseudonymous code, free notes and their joint limits (rad, rad/s), checked here
against the robot's (`server.limits.check_limits`). A therapist gives the patient's reach
instead (`server.therapy.reach.Reach`: the region the hand may go, in cm, and a top hand speed):
the limits are then derived from it (`server.therapy.reach_limits.derive_limits`) and go through
the same check; the reach is kept with the patient for the exercises' checks. Joint limits given
beside a reach are the engineer's: they are the ones kept. New limits of the patient whose
session runs apply at once (`Controller.set_limits`). Every refusal is a CommandError recorded
in the history; a database failure is the StorageError the app answers with 503.
"""

from __future__ import annotations

import shutil

from server.storage.therapy import Conflict, ExerciseRecord, PatientRecord
from server.therapy.context import RequestBody, TherapyContext
from server.limits import LimitsLike, check_limits_of
from server.therapy.reach import Reach
from server.therapy.reach_limits import DerivedLimits, derive_limits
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

    def _limits_of(self, limits: LimitsLike | None,
                   reach: Reach | None) -> tuple[dict[str, list[float]], str]:
        """The limits to keep, checked: `limits` when given (the engineer's), else those derived
        from `reach`; and what the history says of them ("" for limits given). 422 when
        neither is given, or the reach cannot be derived (names where, in cm)."""
        derived: DerivedLimits | None = None
        if reach is not None:
            c = self.ctx.controller
            derived = derive_limits(reach, c.robot, c.robot_limits)
        chosen = limits if limits is not None else derived
        if chosen is None:
            raise CommandError(422, "give the patient's reach (reach: the region the hand may "
                                    "go, in cm, and a top hand speed) or their joint ranges "
                                    "(limits)", {"key": "limits"})
        note = ("" if derived is None or limits is not None else
                f"; joint ranges derived from the reach ({derived.points} points, "
                f"{derived.seconds:.2f} s)")
        return self._check_limits(chosen), note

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

    def create(self, code: str, notes: str, limits: LimitsLike | None, *,
               reach: Reach | None = None, client: str) -> PatientView:
        """A new patient with their `limits`, or the limits derived from their `reach` (both:
        the limits given are kept, the reach too)."""
        request: RequestBody = {"code": code, "reach": reach is not None}
        try:
            checked, note = self._limits_of(limits, reach)
            pid = self.ctx.patients.create(
                code=code, notes=notes, limits=checked,
                reach=None if reach is None else reach.model_dump(mode="json"))
        except CommandError as exc:
            raise self.ctx.refuse("patient", client, exc, request) from None
        except Conflict as exc:
            raise self.ctx.refuse("patient", client, CommandError(409, str(exc), {"key": "code"}),
                                  request) from None
        self.ctx.record("patient", client, f"patient {pid} ({code}) created{note}",
                        request | {"id": pid})
        return self.get(pid)

    def update(self, patient_id: int, *, code: str | None, notes: str | None,
               limits: LimitsLike | None, reach: Reach | None = None, drop_reach: bool = False,
               client: str) -> PatientView:
        """Change what is given: a new `reach` derives new limits (unless `limits` are given
        too: those are kept); `drop_reach` forgets the reach (the limits stay). New limits of
        the patient whose session runs apply at once (through `Controller.set_limits`: refused
        there, nothing is saved)."""
        ctx = self.ctx
        request: RequestBody = {"id": patient_id, "fields": [
            k for k, v in (("code", code), ("notes", notes), ("limits", limits), ("reach", reach))
            if v is not None] + (["reach"] if drop_reach else [])}
        with ctx.lock:
            ctx.patient(patient_id)
            checked: dict[str, list[float]] | None = None      # as the record keeps them
            note = ""
            try:
                if limits is not None or reach is not None:
                    checked, note = self._limits_of(limits, reach)
            except CommandError as exc:
                raise ctx.refuse("patient", client, exc, request) from None
            values: dict[str, object] = {
                k: v for k, v in (("limits", checked), ("code", code), ("notes", notes))
                if v is not None}
            if reach is not None or drop_reach:
                values["reach"] = None if reach is None else reach.model_dump(mode="json")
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
        ctx.record("patient", client, f"patient {patient_id} updated{note}", request)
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
