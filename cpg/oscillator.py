"""Stateful oscillators: thin classes over the compiled kernel (`cpg.kernel`).

`BoundedOscillator` is the integrated programmable CPG with bounded output (paper eq. BMDVO):
its output y stays strictly inside (lower, upper) and |dy| < max_velocity for every finite state,
whatever the motion, the switches or the step size. `UnboundedOscillator` is eq. MDVO.

Both validate their inputs when built or switched, and never raise while stepping: `step()`
returns a `StepStatus`; on anything but OK the last good state is kept, so no NaN escapes.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from cpg import backend, kernel, reference
from cpg.errors import CPGError
from cpg.motion import FourierMotion
from cpg.params import DEFAULT_SATURATION_P, Gains, JointLimits, as_vector
from cpg.status import StepStatus

PhaseOnSwitch = Literal["keep", "nearest"]

#: Phase samples per period for the `nearest` re-anchoring search (then golden-section refined).
_NEAREST_GRID = 512


class _Oscillator:
    _kind: int

    def __init__(self, gains: Gains, motion: FourierMotion, period: float | None, dt: float,
                 phase: float, t: float, kernel_impl: backend.Kernel | None):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise CPGError(f"dt is {dt!r}; it must be a finite number > 0 s")
        if not math.isfinite(phase):
            raise CPGError(f"phase is {phase!r}; it must be finite")
        self.dt = float(dt)
        self._gains = gains
        self._motion = motion
        self._period = motion.play_period(period)
        self._t0 = float(t)
        self._steps = 0
        self.status = StepStatus.OK
        self.fault_count = 0
        n = motion.n
        self._x = np.zeros(2 * n + 1)        # state [s1 (n), s2 (n), phi] (bounded) or [s, ds, phi]
        self._k = np.zeros(2 * n + 1)        # its derivative at the current state
        self._aux = kernel.make_aux()        # V, max |u|, fast rate at the current state
        self._data = kernel.make_data(n, motion.harmonics)
        self._model_k: kernel.Model | None = None
        self._out = np.zeros(3 * n + 1)
        self._out_valid = False
        self._x[2 * n] = phase
        self._empty_samples = np.zeros((0, 3 * n + 2))
        # compiled or interpreted (`cpg.backend`)
        self._kernel = kernel_impl if kernel_impl is not None else backend.active

    # -- model ---------------------------------------------------------------------------------
    def _initial_output(self, motion: FourierMotion, phase: float, position, velocity):
        """(y(0), dy(0)), each (n,): as given (velocity default 0), or on the desired trajectory at
        `phase` when no position is given."""
        n = motion.n
        f, f1, _, _ = motion.evaluate(phase, self._period)
        if position is None:
            pos, vel = f, f1
        else:
            pos, vel = as_vector(position, n, "initial.position"), np.zeros(n)
        if velocity is not None:
            vel = as_vector(velocity, n, "initial.velocity")
        return pos, vel

    def _model(self, motion: FourierMotion, period: float, gamma: float) -> reference.Model:
        raise NotImplementedError

    def _install(self, motion: FourierMotion, period: float, gamma: float, blend: float = 0.0,
                 phase_offset: float = 0.0) -> None:
        """Pack the kernel arguments for (motion, period, gamma) and refresh the derivative; with
        blend > 0 (s) the motion in use so far is blended out over that time."""
        model = self._model(motion, period, gamma)
        self._reference_model = model
        previous = self._model_k if blend > 0 else None
        self._model_k = kernel.pack(model, self._kind, previous, blend, phase_offset)
        if self._data.trig.shape[1] < kernel.harmonics_of(self._model_k):
            self._data = kernel.make_data(self.n, kernel.harmonics_of(self._model_k))
        self._step_args = (*self._model_k, *self._data)   # what every compiled step takes after dt
        self._motion, self._period = motion, period
        self._refresh()

    def _refresh(self) -> StepStatus:
        st = self._kernel.rhs(self._x, *self._model_k, self._data.trig, self._k, self._aux)
        self._out_valid = False
        self.status = StepStatus(st)
        return self.status

    # -- stepping ------------------------------------------------------------------------------
    def step(self) -> StepStatus:
        """One RK4 step of dt. Returns the status; the state is unchanged unless it is OK."""
        st = self._kernel.robust_step(self._x, self._k, self._aux, self.dt, *self._step_args)
        if st == kernel.OK:
            self._steps += 1
            self._out_valid = False
            self.status = StepStatus.OK
        else:
            self.fault_count += 1
            self.status = StepStatus(st)
        return self.status

    def advance(self, steps: int) -> StepStatus:
        """Up to `steps` RK4 steps in one compiled loop; stops at (and returns) the first bad status."""
        return self.advance_sampled(steps, 0, self._empty_samples, 0)[2]

    def advance_sampled(self, steps: int, sample_every: int, samples: np.ndarray, row0: int):
        """Like `advance`, writing [phase, y, dy, ddy, V] rows into samples (rows, 3n+2) after every
        step whose global index is a multiple of sample_every (0: none). Returns (steps done, rows,
        status)."""
        done, rows, st = self._kernel.advance(self._x, self._k, self._aux, self.dt, int(steps), *self._step_args,
                                        int(sample_every), self._steps, samples, int(row0))
        self._steps += done
        self._out_valid = False
        if st != kernel.OK:
            self.fault_count += 1
        self.status = StepStatus(st)
        return done, rows, self.status

    def use_kernel(self, chosen: backend.Kernel) -> None:
        """Step with `chosen` (`cpg.backend`: compiled or interpreted) from now on; exact, since
        the state and the packed arrays stay this oscillator's. Call between steps."""
        self._kernel = chosen

    @property
    def kernel_impl(self) -> backend.Kernel:
        """The kernel this oscillator steps with (`.name`: "compiled" or "interpreted")."""
        return self._kernel

    # -- online changes ------------------------------------------------------------------------
    def set_motion(self, motion: FourierMotion, period: float | None = None,
                   phase_on_switch: PhaseOnSwitch = "keep", blend: float = 0.0) -> None:
        """Switch the desired motion (and its period) now. The shape states are kept, so y and dy
        are continuous; `keep` lets the phase run on (the paper), `nearest` re-anchors it at the
        point of the new cycle closest to the current state in the Lyapunov metric.

        blend (s): 0 switches the right-hand side at once (the paper), so the acceleration reference
        ddy jumps; > 0 blends it from the old motion to the new one with a C2 weight over that time,
        so ddy is continuous too (a switch during a blend starts from the motion being blended in).
        """
        if motion.n != self.n:
            raise CPGError(f"motion '{motion.name}' has {motion.n} joints; this oscillator has {self.n}")
        if phase_on_switch not in ("keep", "nearest"):
            raise CPGError(f"phase_on_switch is {phase_on_switch!r}; allowed: 'keep', 'nearest'")
        if not (isinstance(blend, (int, float)) and math.isfinite(blend) and blend >= 0):
            raise CPGError(f"blend is {blend!r}; it must be a finite number >= 0 s")
        period = motion.play_period(period)
        self._validate_motion(motion, period)
        phase_before = self.phase
        if phase_on_switch == "nearest" and motion.is_periodic:
            self._x[2 * self.n] = self._nearest_phase(motion, period)
        self._install(motion, period, self.gamma, float(blend), phase_before - self.phase)

    def set_period(self, period: float, phase_on_switch: PhaseOnSwitch = "keep") -> None:
        """Play the current motion at another period (s)."""
        self.set_motion(self._motion, period, phase_on_switch)

    def set_gamma(self, gamma: float) -> None:
        """Change the phase coupling online: 0 = trajectory tracking (AS), >> 1 = limit cycle (AOS)."""
        self._gains = self._gains.replace(gamma=gamma)
        self._reference_model = self._reference_model._replace(gamma=self._gains.gamma)
        kernel.set_gamma(self._model_k, self._gains.gamma)   # in place: a blend in progress goes on
        self._refresh()

    def _validate_motion(self, motion: FourierMotion, period: float) -> None:
        pass

    def _nearest_phase(self, motion: FourierMotion, period: float) -> float:
        """The phase (s, in [0, T)) at which the current state is closest to the new cycle in the
        Lyapunov metric (V3 bounded, V1 unbounded): a grid search, then golden-section refinement."""
        model = self._model(motion, period, self.gamma)
        bounded = self._kind == kernel.BOUNDED
        cell = period / _NEAREST_GRID
        grid = np.arange(_NEAREST_GRID) * cell
        best = grid[int(np.argmin(reference.lyapunov_at_phases(self._x, model, grid, bounded)))]
        lo, hi = best - cell, best + cell
        ratio = (math.sqrt(5.0) - 1.0) / 2.0
        for _ in range(30):
            a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
            va, vb = reference.lyapunov_at_phases(self._x, model, np.array([a, b]), bounded)
            if va < vb:
                hi = b
            else:
                lo = a
        return float(((lo + hi) / 2.0) % period)

    # -- outputs -------------------------------------------------------------------------------
    def _outputs(self) -> np.ndarray:
        if not self._out_valid:
            self._kernel.outputs(self._x, self._k, self._aux, self._model_k.params, self._model_k.scal, self._out)
            self._out_valid = True
        return self._out

    @property
    def n(self) -> int:
        return self._motion.n

    @property
    def t(self) -> float:
        """Time (s) since the start, counted in whole steps so it does not drift."""
        return self._t0 + self._steps * self.dt

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def phase(self) -> float:
        """phi (s): runs at rate 1 once converged; phi - t is the phase offset."""
        return float(self._x[2 * self.n])

    @property
    def y(self) -> np.ndarray:
        """Position reference, shape (n,), rad."""
        return self._outputs()[: self.n].copy()

    @property
    def dy(self) -> np.ndarray:
        """Velocity reference, shape (n,), rad/s."""
        return self._outputs()[self.n: 2 * self.n].copy()

    @property
    def ddy(self) -> np.ndarray:
        """Acceleration reference (feed-forward), shape (n,), rad/s^2."""
        return self._outputs()[2 * self.n: 3 * self.n].copy()

    @property
    def lyapunov(self) -> float:
        """V3 (bounded) or V1 (unbounded) at the current state: 0 on the desired trajectory."""
        return kernel.lyapunov(self._aux)

    @property
    def state(self) -> np.ndarray:
        """The raw state [s1 (n), s2 (n), phi] (bounded) or [s, ds, phi] (unbounded), a copy."""
        return self._x.copy()

    @property
    def motion(self) -> FourierMotion:
        return self._motion

    @property
    def period(self) -> float | None:
        """The period the motion is played at (s); None for a constant posture."""
        return self._period if self._motion.is_periodic else None

    @property
    def gamma(self) -> float:
        return self._gains.gamma

    @property
    def blending(self) -> float:
        """Weight of the new motion during a blended switch, in (0, 1); 1.0 when no blend is active."""
        return kernel.blend_weight(self._model_k)

    @property
    def gains(self) -> Gains:
        return self._gains

    def desired(self) -> tuple[np.ndarray, np.ndarray]:
        """(f, f') of the active motion at the current phase, each (n,)."""
        f, f1, _, _ = self._motion.evaluate(self.phase, self._period)
        return f, f1


class BoundedOscillator(_Oscillator):
    """The integrated programmable CPG with bounded output (2n+1 states).

    Args:
        limits: strict joint bounds (rad, rad/s).
        gains: B, K, D (K_i D_i > B_i^2), gamma, p (see `Gains`).
        motion: the desired motion; `period` plays it at another period (s), default its own.
        dt: RK4 step (s).
        position, velocity: initial output y(0) (n,) rad and dy(0) (n,) rad/s, strictly inside the
            limits; default: on the desired trajectory at `phase`.
        phase: initial phi (s); t: initial time (s).
        kernel_impl: the kernel to step with (`cpg.backend`); default `cpg.backend.active`.
    """

    _kind = kernel.BOUNDED

    def __init__(self, limits: JointLimits, gains: Gains, motion: FourierMotion, period: float | None = None,
                 dt: float = 0.001, position=None, velocity=None, phase: float = 0.0, t: float = 0.0,
                 kernel_impl: backend.Kernel | None = None):
        if motion.n != limits.n:
            raise CPGError(f"motion '{motion.name}' has {motion.n} joints but the limits have {limits.n}")
        self.limits = limits
        self._gain_arrays = gains.broadcast(limits.n, bounded=True)
        super().__init__(gains, motion, period, dt, phase, t, kernel_impl)
        self._validate_motion(motion, self._period)
        n = limits.n
        pos, vel = self._initial_output(motion, phase, position, velocity)
        limits.check_state(pos, vel)
        self._x[:n] = np.arctanh((pos - limits.center) / limits.half_range)
        self._x[n: 2 * n] = np.arctanh(vel / limits.max_velocity)
        self._install(motion, self._period, gains.gamma)

    def _validate_motion(self, motion: FourierMotion, period: float) -> None:
        motion.check(self.limits, period)  # memoised on the motion: free after the first call

    def _psi_p(self, motion: FourierMotion, period: float) -> float:
        p = self._gains.p
        if p is None:
            return 0.0
        if p == "auto":
            return 0.0 if motion.theorem2_holds(self.limits, period) else DEFAULT_SATURATION_P
        return float(p)

    @property
    def psi_mode(self) -> Literal["exact", "saturated"]:
        """Which psi is in use for the active motion: the exact atanh(u) or the smooth saturation.

        "saturated" has a price on a motion outside Theorem 2's condition: the attracting cycle is
        not exactly the desired one. With p = 8 on the biped's 80 cm / 1.7 s gait phi - t drifts by
        about -3.75 ms/s and y tracks f(phi) to within ~0.01 rad; p = 16 cuts that to -0.2 ms/s and
        7e-4 rad (docs/math.md, "psi: exact, or the smooth saturation")."""
        return "exact" if kernel.psi_exponent(self._model_k) == 0.0 else "saturated"

    def _model(self, motion: FourierMotion, period: float, gamma: float) -> reference.Model:
        B, K, D = self._gain_arrays
        offset, cos, sin = motion.coefficients()
        return reference.Model(offset, cos, sin, 2.0 * math.pi / period, self.limits.center,
                               self.limits.half_range, self.limits.max_velocity, B, K, D, float(gamma),
                               self._psi_p(motion, period))

    def terms(self) -> dict[str, np.ndarray]:
        """All intermediate quantities of the bounded oscillator (docs/math.md) at the current state,
        computed by the numpy reference."""
        return reference.bounded_terms(self._x, self._reference_model)

    def error_s1(self) -> np.ndarray:
        """e1 = s1 - g_p(phi), shape (n,): the shape-state position error."""
        return self.terms()["e1"]


class UnboundedOscillator(_Oscillator):
    """The programmable oscillator of paper eq. MDVO (no output bounds). Same API as the bounded one;
    `limits` is not used and D is ignored."""

    _kind = kernel.UNBOUNDED

    def __init__(self, gains: Gains, motion: FourierMotion, period: float | None = None, dt: float = 0.001,
                 position=None, velocity=None, phase: float = 0.0, t: float = 0.0,
                 kernel_impl: backend.Kernel | None = None):
        self._gain_arrays = gains.broadcast(motion.n, bounded=False)
        super().__init__(gains, motion, period, dt, phase, t, kernel_impl)
        n = motion.n
        self._x[:n], self._x[n: 2 * n] = self._initial_output(motion, phase, position, velocity)
        self._install(motion, self._period, gains.gamma)

    psi_mode = None

    def _model(self, motion: FourierMotion, period: float, gamma: float) -> reference.Model:
        B, K, D = self._gain_arrays
        offset, cos, sin = motion.coefficients()
        zeros = np.zeros(motion.n)
        return reference.Model(offset, cos, sin, 2.0 * math.pi / period, zeros, zeros + 1.0, zeros + 1.0,
                               B, K, D, float(gamma), 0.0)


def prepare(motion: FourierMotion, limits: JointLimits, period: float | None = None) -> float:
    """Validate (raising a clear error) and cache everything a switch to (motion, period) needs, so
    `set_motion` in a real-time loop is cheap. Returns the period that will be played (s)."""
    period = motion.play_period(period)
    motion.check(limits, period)          # both memoised on the motion
    motion.theorem2_holds(limits, period)
    return period
