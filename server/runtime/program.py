"""A program being played by the runtime: its timeline state (`Program`) and the step that
applies each entry when it is due (`ProgramPlayer._run_program`, once a tick)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from server.runtime.commands import ProgramEntry, RuntimeEvent, Setpoint
from server.runtime.shared import HOLD_ID
from server.station import State

#: what a program's rest (an entry with motion HOLD_ID) is called in events
REST_NAME = "rest"


@dataclass
class Program:
    """A timeline being played: entries in program time, which advances only while running."""

    entries: tuple[ProgramEntry, ...]
    next_index: int = 0
    elapsed: float = 0.0
    state: str = "running"          # running | paused | finished | cancelled
    #: program time at which the last entry was applied (s), and the cycles its motion has
    #: played since (counted while running and settled, from the phase)
    mark_elapsed: float = 0.0
    cycles: float = 0.0
    last_phase: float | None = None
    #: the history row that started it (what the recording names it by; 0: none)
    program_id: int = 0

    def current_set(self) -> int | None:
        """The set (from 0) of the entry being played while the program runs or is paused;
        None for a rest, a timeline's entry, or before the first and after the last entry."""
        if self.state not in ("running", "paused") or self.next_index == 0:
            return None
        return self.entries[self.next_index - 1].set_index

    def due(self, entry: ProgramEntry) -> bool:
        """Whether `entry` (the next one) is due now."""
        if entry.after_cycles is not None:
            return self.cycles >= entry.after_cycles - 1e-9
        if entry.after_s is not None:
            return self.elapsed - self.mark_elapsed >= entry.after_s - 1e-9
        return entry.t <= self.elapsed + 1e-9


class ProgramPlayer:
    """The runtime's program steps (a part of `server.runtime.tick.Runtime`, whose state they
    use: `program`, `setpoint`, `resume_to`, `station`, `osc`, `dt`, `motion_names`, and its
    `_emit`, `_rest`, `_play`)."""

    def _run_program(self, steps: int) -> None:
        """Advance program time by `steps` loop periods and apply every entry that is due."""
        program = self.program
        if program is None or program.state not in ("running", "paused"):
            return
        phase = float(self.osc.phase)
        last, program.last_phase = program.last_phase, phase
        if program.state != "running":
            return
        program.elapsed += steps * self.dt
        period = self.setpoint.period
        if last is not None and period and self.setpoint.motion != HOLD_ID and self.settled \
                and 0.0 <= phase - last < 0.5 * period:
            # a repetition counts once the arm is on the exercise's cycle (settled), never while
            # it joins it; a jump of the phase at a switch is no movement
            program.cycles += (phase - last) / period
        entries = program.entries
        while program.next_index < len(entries) and program.due(entries[program.next_index]):
            index = program.next_index
            entry = entries[index]
            program.next_index += 1
            program.mark_elapsed, program.cycles = program.elapsed, 0.0
            previous = self.setpoint
            try:
                if entry.motion == HOLD_ID:
                    self._rest()
                else:
                    same = not previous.held and previous.motion == entry.motion
                    if not (same and previous.period == entry.period):
                        self._play(entry.motion, entry.period, same_phase=same)
                self.setpoint = Setpoint(motion=entry.motion, period=entry.period,
                                         gamma=previous.gamma)
                self.resume_to = None
                name = REST_NAME if entry.motion == HOLD_ID else self.motion_names[entry.motion]
                self._emit(RuntimeEvent(
                    kind="program_step", accepted=True, seq=self._frame_seq, t=self._frame_t,
                    message=name + (f" at {entry.period:g} s" if entry.period is not None else ""),
                    previous=previous, new=self.setpoint,
                    request={"index": index, "t": entry.t, "motion": name,
                             "period": entry.period, "set_index": entry.set_index}))
            except Exception as exc:  # noqa: BLE001 - validated already; report and go on
                self._emit(RuntimeEvent(
                    kind="program_step", accepted=False, seq=self._frame_seq, t=self._frame_t,
                    message=f"entries[{index}]: {exc}", previous=previous, new=previous))
        if program.next_index >= len(entries):
            program.state = "finished"
            self._still_if_resting()
            self._emit(RuntimeEvent(
                kind="program_end", accepted=True, seq=self._frame_seq, t=self._frame_t,
                message=f"program finished: {len(entries)} entries applied",
                previous=self.setpoint, new=self.setpoint))

    def _cancel_program(self, reason: str) -> None:
        program = self.program
        if program is not None and program.state in ("running", "paused"):
            program.state = "cancelled"
            self._emit(RuntimeEvent(
                kind="program_cancel", accepted=True, seq=self._frame_seq, t=self._frame_t,
                message=f"program cancelled ({reason}) after {program.next_index} of "
                        f"{len(program.entries)} entries", previous=self.setpoint,
                new=self.setpoint, request={"reason": reason}))

    def _still_if_resting(self) -> None:
        """A program's rest with no program to go on is the station at rest: `still`."""
        if self.setpoint.motion == HOLD_ID and not self.setpoint.held:
            self.setpoint = replace(self.setpoint, held=True)
            self.station = State.STILL
