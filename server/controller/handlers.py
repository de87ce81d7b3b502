"""The command handlers: each checks what a client asked for and has the executor send it.

One method per state-changing request (the stop aside: `CommandExecutor.hold`). Each is admitted
(429 when too many are in flight), takes the command lock, validates the request once (a
refusal is recorded and raised as `CommandError`), builds the runtime's typed command and takes
its place in line (`CommandExecutor.begin`); the frequent ones (a motion or period, gamma,
Resume, a program's cancel) then release the lock and wait for their row and answer
(`CommandExecutor.finish`), so the next command is checked meanwhile. Those whose answer
changes what the next one is checked against (an added motion, new bounds, a program sent)
keep the lock until it is reflected here. The `Controller` methods with the same names
document each request.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from server.controller import program
from server.controller.catalogue import MotionCatalogue
from server.controller.executor import CommandExecutor
from server.controller.readmodel import ReadModel
from server.controller.recorder import RequestBody
from server.records import CommandResult, ExerciseSet, JSONObject, MotionInfo, ProgramResult
from server.runtime.commands import (AddMotion, CancelProgram, MotionData, Resume, SetGamma,
                                     SetLimits, StartProgram, SwitchMotion)
from server.station import Event as StationEvent
from server.station import State as StationState
from server.validation import CommandError, check_owner

if TYPE_CHECKING:
    from cpg import FourierMotion

__all__ = ["CommandHandlers"]


class CommandHandlers:
    """The requests against `catalogue` (motions, bounds, the validator) and `read` (what
    plays now), sent through `executor`. `patient` is the one on the station (None: nobody):
    a patient's exercise plays only in their session."""

    def __init__(self, catalogue: MotionCatalogue, read: ReadModel,
                 executor: CommandExecutor) -> None:
        self.catalogue = catalogue
        self.read = read
        self.executor = executor

    def command(self, motion: str | None, period: float | None, *, client: str,
                patient: int | None) -> CommandResult:
        request: RequestBody = {"motion": motion, "period": period}
        with self.executor.admitted("command", client, request):
            return self._command(motion, period, request, client, patient)

    def _command(self, motion: str | None, period: float | None, request: RequestBody,
                 client: str, patient: int | None) -> CommandResult:
        executor, validator = self.executor, self.catalogue.validator
        with executor.lock:
            if motion is None:          # a period alone: for the motion the line leaves playing
                executor.wait_for(everything=False)
            with executor.refusals("command", client, request):
                if motion is None and period is None:
                    raise CommandError(422, "a command needs `motion`, `period` or both", {})
                if period is not None:
                    period = validator.period(period)
                info = validator.lookup(motion if motion is not None
                                        else self.read.current_motion())
                if motion is None and info.kind != "periodic":
                    raise CommandError(
                        422, f"current motion {info.name!r} is a posture; a period needs a "
                             f"periodic motion", {"key": "period", "motion": info.name})
                check_owner(info, patient)
                target = validator.resolve_period(info, period)
            ticket = executor.begin("command", client, request,
                                    lambda i: SwitchMotion(id=i, motion=info.id, period=target),
                                    StationEvent.PLAY, changes_play=motion is not None)
        return executor.finish(ticket)

    def set_mode(self, gamma: float, *, client: str) -> CommandResult:
        request: RequestBody = {"gamma": gamma}
        executor = self.executor
        with executor.admitted("mode", client, request):
            with executor.lock:
                with executor.refusals("mode", client, request):
                    value = self.catalogue.validator.gamma(gamma)
                ticket = executor.begin("mode", client, request,
                                        lambda i: SetGamma(id=i, gamma=value), StationEvent.TUNE,
                                        changes_play=False)
            return executor.finish(ticket)

    def resume(self, *, client: str) -> CommandResult:
        with self.executor.admitted("resume", client, {}):
            return self._resume(client)

    def _resume(self, client: str) -> CommandResult:
        executor = self.executor
        with executor.lock:
            executor.wait_for(everything=True)       # Resume is checked against what plays
            snapshot = self.read.snapshot()
            executor.check_station(StationEvent.RESUME, "resume", client, {})
            # a stop caught the arm moving into new bounds: Resume settles on into them
            settling = snapshot is not None and snapshot.station == StationState.STOPPED \
                and snapshot.limits_pending
            if not settling:
                with executor.refusals("resume", client, {}):
                    if snapshot is None or not snapshot.held:
                        raise CommandError(409, "not holding: nothing to resume", {"held": False})
                    if snapshot.resume_motion is None:
                        raise CommandError(409, "nothing to resume: no motion was playing before "
                                                "the hold; send a command", {"held": True})
            ticket = executor.begin("resume", client, {}, lambda i: Resume(id=i),
                                    StationEvent.RESUME, changes_play=True)
        return executor.finish(ticket)

    def add_motion(self, motion: FourierMotion, *, description: str, client: str,
                   owner: int | None) -> MotionInfo:
        request: RequestBody = {"name": getattr(motion, "name", None)}
        catalogue, executor = self.catalogue, self.executor
        with executor.admitted("add_motion", client, request), executor.lock:
            with executor.refusals("add_motion", client, request):
                info = catalogue.new_motion(motion, description, owner)
            data = MotionData.of(motion)
            executor.execute("add_motion", client, request,
                             lambda i: AddMotion(id=i, motion_id=info.id, motion=data),
                             StationEvent.TUNE)
            catalogue.add(info, data, self.read.supervisor)
            return MotionInfo(name=info.name, kind="periodic", nominal_period=info.nominal_period,
                              t_min=info.t_min, description=description)

    def set_limits(self, lower: object, upper: object, max_velocity: object, *,
                   client: str) -> CommandResult:
        request: RequestBody = {"lower": lower, "upper": upper, "max_velocity": max_velocity}
        catalogue, executor = self.catalogue, self.executor
        with executor.admitted("limits", client, request), executor.lock:
            with executor.refusals("limits", client, request):
                limits = catalogue.check_limits(lower, upper, max_velocity)
            limits_id = catalogue.next_limits_id()
            result = executor.execute("limits", client, request, lambda i: SetLimits(
                id=i, limits_id=limits_id, lower=tuple(limits.lower.tolist()),
                upper=tuple(limits.upper.tolist()),
                max_velocity=tuple(limits.max_velocity.tolist())), StationEvent.LIMITS)
            catalogue.use_limits(limits, limits_id, self.read.supervisor)
            return result

    def start_program(self, entries: list[JSONObject], *, client: str,
                      patient: int | None) -> JSONObject:
        request: RequestBody = {"entries": entries}
        with self.executor.admitted("program", client, request), self.executor.lock:
            self.executor.wait_for(everything=True)      # entries without a motion: what plays
            with self.executor.refusals("program", client, request):
                compiled = program.timeline(self.catalogue.validator, entries,
                                            self.read.current_motion(), patient)
            return self._start(compiled, request, client)

    def start_sets(self, sets: Sequence[ExerciseSet], *, rest_s: float, client: str,
                   patient: int | None) -> JSONObject:
        request: RequestBody = {"sets": [s.model_dump(exclude_none=True) for s in sets],
                                "rest_s": rest_s}
        with self.executor.admitted("program", client, request), self.executor.lock:
            with self.executor.refusals("program", client, request):
                compiled = program.sets(self.catalogue.validator, sets, rest_s, patient)
            return self._start(compiled, request, client)

    def _start(self, compiled: program.Compiled, request: RequestBody,
               client: str) -> JSONObject:
        """Send a checked program (command lock held) and remember it."""
        result = self.executor.execute("program", client, request,
                                       lambda i: StartProgram(id=i, entries=compiled.commands),
                                       StationEvent.PROGRAM)
        self.read.program, self.read.program_client = compiled, client
        return ProgramResult(message=result.message,
                             program=self.read.program_status()).model_dump()

    def cancel_program(self, *, client: str) -> JSONObject:
        executor = self.executor
        with executor.admitted("program_cancel", client, {}):
            with executor.lock:
                executor.wait_for(everything=True)   # checked against the program running
                snapshot = self.read.snapshot()
                with executor.refusals("program_cancel", client, {}):
                    if snapshot is None or snapshot.program_state not in ("running", "paused"):
                        raise CommandError(409, "no program is running", {})
                ticket = executor.begin(
                    "program_cancel", client, {"reason": "cancelled by client"},
                    lambda i: CancelProgram(id=i, reason="cancelled by client"),
                    StationEvent.CANCEL, changes_play=True)
            result = executor.finish(ticket)
            return ProgramResult(message=result.message,
                                 program=self.read.program_status()).model_dump()
