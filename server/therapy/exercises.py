"""Exercises designed live for a patient: built, added to the motions, saved to the patient.

A form (`motions.exercises.parse_exercise`) is checked against the patient's reach when they
have one (`server.therapy.reach_checks`: the designed path inside the region, the hand no
faster than the top speed; refused in cm), built against the patient's limits in the build
worker process (`motions.exercises.build_in_worker`; the calling route runs in a thread of the
server's pool, never on the event loop), added to the motions every client can play
(`Controller.add_motion`) and saved to the patient, so that a session started after a restart
adds it again (`readd`).
"""

from __future__ import annotations

import logging
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

import numpy as np

import cpg
from server.storage import StorageError
from server.storage.therapy import Conflict
from server.therapy.context import RequestBody, TherapyContext, one_line
from server.therapy.reach import stored_reach
from server.therapy.reach_checks import outside_refusal, speed_refusal
from server.therapy.views import ExerciseBuilt, SkippedExercise
from server.validation import CommandError

if TYPE_CHECKING:
    from motions.exercises import Exercise

log = logging.getLogger(__name__)

#: longest wait for one exercise build in the worker, s
BUILD_TIMEOUT_S = 120.0


class Exercises:
    """Builds and re-adds the patients' exercises (see the module doc)."""

    def __init__(self, ctx: TherapyContext) -> None:
        self.ctx = ctx

    def build(self, patient_id: int, spec: Exercise, *, client: str,
              preview: bool = False) -> ExerciseBuilt:
        """Build `spec` (a parsed exercise form) against the patient's limits in the worker,
        add it to the motions and save it to the patient (`preview`: build and answer only,
        nothing added or saved). 422 naming, in cm, the part of the path outside the patient's
        reach or the period their top hand speed needs, or the part of the shape, the joint and
        the limit when it cannot be done; 409 when the name is taken."""
        from motions.exercises import ExerciseRefused, build_in_worker, describe

        ctx = self.ctx
        request: RequestBody = {"patient": patient_id, "name": spec.name, "shape": spec.shape,
                                "preview": preview}
        c = ctx.controller
        try:
            patient = ctx.patients.get(patient_id)
            if patient is None:
                raise CommandError(422, f"patient: no patient with id {patient_id}",
                                   {"key": "patient"})
            if not preview and (spec.name in c.motions
                                or ctx.patients.exercise_named(spec.name) is not None):
                raise CommandError(409, f"a motion named {spec.name!r} exists already; choose "
                                        "another name", {"key": "name"})
        except CommandError as exc:
            raise ctx.refuse("exercise", client, exc, request) from None
        limits = cpg.JointLimits(**patient.limits)
        reach = stored_reach(patient.reach)
        outside = None if reach is None else outside_refusal(spec, reach)
        if outside is not None:
            raise ctx.refuse("exercise", client, outside, request)
        try:
            build = build_in_worker(spec, limits, timeout=BUILD_TIMEOUT_S)
        except ExerciseRefused as refusal:
            too_fast = (None if reach is None or refusal.reason != "speed_limit" else
                        speed_refusal(spec, reach, refusal.t_min))
            if too_fast is not None:
                raise ctx.refuse("exercise", client, too_fast, request) from None
            facts = refusal.to_dict()
            facts["key"] = "limits" if refusal.joint is not None else "exercise"
            raise ctx.refuse("exercise", client, CommandError(422, refusal.message, facts),
                             request) from None
        except (TimeoutError, BrokenProcessPool) as exc:
            raise CommandError(503, f"the exercise was not built: the build worker "
                                    f"{'took too long' if isinstance(exc, TimeoutError) else 'died'}"
                                    "; try again", {"worker": "unavailable"}) from None
        except Exception as exc:  # noqa: BLE001 - the pipeline failed on these values
            log.warning("therapy: exercise %r not built: %r", spec.name, exc)
            raise ctx.refuse("exercise", client, CommandError(
                422, f"exercise {spec.name!r} could not be built from these values "
                     f"({one_line(exc, 200)}): change the size, centre or period",
                {"key": "exercise", "reason": "build_failed"}), request) from None
        too_fast = None if reach is None else speed_refusal(spec, reach, build.t_min)
        if too_fast is not None:
            raise ctx.refuse("exercise", client, too_fast, request)
        description = describe(spec)
        path = np.asarray(build.path, dtype=np.float64).tolist()
        answer: ExerciseBuilt = {
            "name": spec.name, "patient": patient_id, "description": description,
            "t_min": float(build.t_min), "t_min_robot": float(build.t_min_robot),
            "fit_error_mm": float(build.fit_error_mm), "period": float(spec.period),
            "harmonics": int(build.harmonics), "path": path}
        if preview:
            return answer
        c.add_motion(build.motion, description=description, client=client, owner=patient_id)
        try:
            ctx.patients.add_exercise(
                patient_id, name=spec.name, description=description,
                spec=spec.model_dump(mode="json"), record=build.library_record(), path=path,
                t_min=build.t_min, fit_error_mm=build.fit_error_mm)
        except Conflict as exc:
            raise CommandError(409, str(exc), {"key": "name"}) from None
        except StorageError as exc:
            # not the app's plain 503: the motion was added, only the saving failed
            raise CommandError(503, f"the exercise {spec.name!r} can be played now but was not "
                                    f"saved to the patient: {exc}", {"storage": "unavailable"}) from None
        ctx.record("exercise", client, f"exercise {spec.name!r} built for patient "
                                       f"{patient_id}: {description}", request)
        return answer

    def readd(self, patient_id: int, client: str) -> list[SkippedExercise]:
        """Add the patient's saved exercises the controller does not have (after a restart);
        returns the ones that could not be added, with the reason."""
        from motions.library import entry_from_record

        controller = self.ctx.controller
        skipped: list[SkippedExercise] = []
        for e in self.ctx.patients.exercises(patient_id):
            if e.name in controller.motions:
                continue
            try:
                entry = entry_from_record(e.record, source=f"saved exercise {e.name!r}")
                controller.add_motion(entry.motion, description=e.description,
                                      client=client, owner=patient_id)
            except (CommandError, ValueError) as exc:
                reason = exc.message if isinstance(exc, CommandError) else str(exc)
                log.warning("therapy: saved exercise %r not added: %s", e.name, reason)
                skipped.append({"name": e.name, "reason": reason})
        return skipped


__all__ = ["BUILD_TIMEOUT_S", "Exercises"]
