"""Scenario files: a JSON description of one CPG run (limits, gains, motions, a timeline of
switches), validated with pydantic, simulated with the compiled kernel, written as CSV.

The file format is a contract (see docs/scenarios.md). Units: rad, rad/s, s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from cpg.csvtable import Column, matrix_columns, write_csv
from cpg.errors import CPGError
from cpg.motion import FourierMotion, motion_from_dict
from cpg.oscillator import BoundedOscillator, UnboundedOscillator
from cpg.params import Gains, JointLimits
from cpg.status import StepStatus
from cpg.timeline import Entry, Timeline, play

Number = float
Vector = list[float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class LimitsSpec(_Strict):
    lower: Vector
    upper: Vector
    max_velocity: Vector


class GainsSpec(_Strict):
    B: Union[Number, Vector] = 15.0
    K: Union[Number, Vector] = 10.0
    D: Optional[Union[Number, Vector]] = None
    gamma: Number = 10.0
    # key absent -> "auto": exact psi where Theorem 2 holds, the saturation (p = 8) elsewhere
    p: Optional[Union[Number, Literal["auto"]]] = "auto"


class InitialSpec(_Strict):
    position: Vector
    velocity: Optional[Vector] = None
    phase: Number = 0.0


class TimelineEntry(_Strict):
    t: Number = Field(ge=0)
    motion: str
    period: Optional[Number] = Field(default=None, gt=0)
    # ours: blend the right-hand side into the new motion over this time (s) so ddy is continuous
    blend: Number = Field(default=0.0, ge=0)


class Scenario(_Strict):
    """A validated scenario. Build it with `load_scenario`, which also checks cross-field rules."""

    oscillator: Literal["bounded", "unbounded"] = "bounded"
    limits: Optional[LimitsSpec] = None
    gains: GainsSpec = GainsSpec()
    dt: Number = Field(default=0.001, gt=0)
    duration: Number = Field(gt=0)
    sample_every: int = Field(default=10, ge=1)
    initial: InitialSpec
    motions: dict[str, dict[str, Any]]
    timeline: list[TimelineEntry] = Field(min_length=1)
    phase_on_switch: Literal["keep", "nearest"] = "keep"

    @field_validator("motions")
    @classmethod
    def _some_motion(cls, value):
        if not value:
            raise ValueError("at least one motion is needed")
        return value


def _pydantic_message(err: ValidationError) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "scenario"
    value = first.get("input")
    shown = "" if isinstance(value, (dict, list)) else f" (got {value!r})"
    return f"{where}: {first['msg']}{shown}"


class LoadedScenario:
    """A scenario whose every cross-field rule has been checked; ready to `simulate`."""

    def __init__(self, spec: Scenario):
        self.spec = spec
        self.bounded = spec.oscillator == "bounded"
        self.motions: dict[str, FourierMotion] = {
            name: motion_from_dict(name, m) for name, m in spec.motions.items()
        }
        sizes = {name: m.n for name, m in self.motions.items()}
        n = len(spec.initial.position)
        for name, size in sizes.items():
            if size != n:
                raise CPGError(f"motions.{name} has {size} joints but initial.position has {n}")
        self.n = n
        g = spec.gains
        if self.bounded:
            if spec.limits is None:
                raise CPGError("limits: missing; the bounded oscillator needs lower, upper and max_velocity")
            if g.D is None:
                raise CPGError("gains.D: missing; the bounded oscillator needs D > 0 with K_i D_i > B_i^2")
            self.limits: JointLimits | None = JointLimits(spec.limits.lower, spec.limits.upper,
                                                          spec.limits.max_velocity)
            if self.limits.n != n:
                raise CPGError(f"limits have {self.limits.n} joints but initial.position has {n}")
        else:
            if spec.limits is not None:
                raise CPGError("limits: the unbounded oscillator enforces no limits; remove the key "
                               "or use \"oscillator\": \"bounded\"")
            if g.D is not None:
                raise CPGError("gains.D: the unbounded oscillator has no D; remove the key")
            self.limits = None
        self.gains = Gains(B=tuple(g.B) if isinstance(g.B, list) else g.B,
                           K=tuple(g.K) if isinstance(g.K, list) else g.K,
                           D=tuple(g.D) if isinstance(g.D, list) else g.D, gamma=g.gamma, p=g.p)
        self.gains.broadcast(n, bounded=self.bounded)
        # timeline: known motions, ascending times starting at 0, feasible periods
        entries = spec.timeline
        if entries[0].t != 0:
            raise CPGError(f"timeline[0].t is {entries[0].t:g}; the first entry must be at t = 0")
        for i, e in enumerate(entries):
            if e.motion not in self.motions:
                raise CPGError(f"timeline[{i}].motion: unknown motion {e.motion!r}; "
                               f"known: {', '.join(sorted(self.motions))}")
            if i and e.t < entries[i - 1].t:
                raise CPGError(f"timeline[{i}].t is {e.t:g}, before timeline[{i - 1}].t = {entries[i - 1].t:g}; "
                               "entries must be in time order")
            if e.t > spec.duration:
                raise CPGError(f"timeline[{i}].t is {e.t:g} s, after the end of the run (duration {spec.duration:g} s)")
            if self.limits is not None:
                try:
                    self.motions[e.motion].check(self.limits, e.period)
                except CPGError as exc:
                    raise CPGError(f"timeline[{i}] ({e.motion}): {exc}") from None

    def build_oscillator(self):
        spec, first = self.spec, self.spec.timeline[0]
        motion = self.motions[first.motion]
        init = spec.initial
        velocity = init.velocity if init.velocity is not None else [0.0] * self.n
        if self.bounded:
            return BoundedOscillator(self.limits, self.gains, motion, first.period, spec.dt,
                                     position=init.position, velocity=velocity, phase=init.phase)
        return UnboundedOscillator(self.gains, motion, first.period, spec.dt, position=init.position,
                                   velocity=velocity, phase=init.phase)


def load_scenario(source: Union[str, Path, dict]) -> LoadedScenario:
    """Parse and validate a scenario (a path to JSON, or a dict). Raises CPGError with one line."""
    if isinstance(source, (str, Path)):
        path = Path(source)
        try:
            text = path.read_text()
        except OSError as exc:
            raise CPGError(f"cannot read scenario file {str(path)!r}: {exc.strerror}") from None
        try:
            source = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CPGError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if not isinstance(source, dict):
        raise CPGError("scenario: expected a JSON object at the top level")
    try:
        spec = Scenario.model_validate(source)
    except ValidationError as exc:
        raise CPGError(_pydantic_message(exc)) from None
    return LoadedScenario(spec)


class SimulationResult:
    """Sampled outputs of a run.

    Attributes:
        columns: CSV header, `t, phase, motion, q1..qn, dq1..dqn, ddq1..ddqn, lyapunov`.
        t (rows,), phase (rows,), motion (rows,) names, q/dq/ddq (rows, n), lyapunov (rows,).
        psi_modes: per timeline entry, "exact" or "saturated" (bounded) / None (unbounded).
    """

    def __init__(self, n: int, t, phase, motion, q, dq, ddq, lyapunov, psi_modes):
        self.n = n
        self.t, self.phase, self.motion = t, phase, motion
        self.q, self.dq, self.ddq, self.lyapunov = q, dq, ddq, lyapunov
        self.psi_modes = psi_modes
        self.columns = [c.name for c in self._table()]

    def _table(self) -> list[Column]:
        return [Column("t", self.t, ".6f"), Column("phase", self.phase, ".9f"), Column("motion", self.motion, ""),
                *matrix_columns("q", self.q), *matrix_columns("dq", self.dq), *matrix_columns("ddq", self.ddq),
                Column("lyapunov", self.lyapunov)]

    def to_csv(self, path: Union[str, Path, None] = None) -> str:
        """Write the CSV to `path` (or return it as text when path is None)."""
        return write_csv(self._table(), path)


def simulate(scenario: Union[LoadedScenario, str, Path, dict]) -> SimulationResult:
    """Run a scenario with fixed-step RK4 and return its samples (a row at t = 0 and one every
    `sample_every` steps). Raises CPGError if the state would become non-finite or the exact psi
    (gains.p = null) meets |u| >= 1; the message names the time and the joint."""
    sc = scenario if isinstance(scenario, LoadedScenario) else load_scenario(scenario)
    spec, n = sc.spec, sc.n
    osc = sc.build_oscillator()
    first = spec.timeline[0]
    # the oscillator starts on entry 0; play applies the others
    switches = tuple(Entry(e.t, sc.motions[e.motion], e.period, e.blend, spec.phase_on_switch)
                     for e in spec.timeline[1:])
    first_psi = getattr(osc, "psi_mode", None)
    run = play(osc, Timeline(switches, spec.duration), sample_every=spec.sample_every)
    if run.status != StepStatus.OK:
        raise CPGError(_fault_message(osc, run.status))
    samples = run.samples
    labels = [first.motion] + [e.motion for e in spec.timeline[1:]]
    names = np.array(labels, dtype=object)[run.row_entry + 1]
    t = np.arange(samples.shape[0]) * spec.sample_every * spec.dt
    return SimulationResult(n, t, samples[:, 0], names, samples[:, 1:n + 1], samples[:, n + 1:2 * n + 1],
                            samples[:, 2 * n + 1:3 * n + 1], samples[:, 3 * n + 1],
                            [first_psi] + run.psi_modes)


def _fault_message(osc, status: StepStatus) -> str:
    t = osc.t
    if status == StepStatus.PSI_DOMAIN:
        u = np.abs(osc.terms()["u"])
        j = int(np.argmax(u))
        return (f"gains.p is null (exact psi) but |u| reached {u[j]:.4g} >= 1 at joint {j + 1} near t = {t:.4f} s; "
                "give a saturation exponent (e.g. \"p\": 8) or drop the key for the automatic choice")
    return (f"the state became non-finite in the step starting at t = {t:.4f} s (the oscillator kept the "
            "last good state); reduce dt or start farther from the limits")
