"""A simulated arm: rigid-body dynamics (Pinocchio ABA) under a joint-space computed-torque controller.

It stands wherever a real robot would sit: it takes the CPG's reference (q_ref, dq_ref, ddq_ref)
each control period and returns "measured" joint positions and velocities.

Controller (on the nominal model, the one from the URDF):

    e = q_ref - q,   a_cmd = ddq_ref + Kp e + Ki int(e) + Kd (dq_ref - dq)
    tau = M(q) a_cmd + C(q, dq) dq + g(q)          (pinocchio RNEA), clipped to the URDF effort limits

Plant: the same model plus an optional payload at the end effector the controller does not know
about (e.g. the patient's forearm on the handle), integrated by ABA with semi-implicit Euler
(dq += ddq h, then q += dq h). The servo loop runs at h = dt / ceil(dt / MAX_SERVO_PERIOD), so a
slow caller (dt = 10 ms, say) still gets a stable 1 kHz servo with the reference held over dt.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from motions.robots import Robot

#: Default outer-loop gains: a critically damped pair at 20 rad/s plus a slow integral
#: (stable while Kd Kp > Ki).
DEFAULT_KP = 400.0
DEFAULT_KD = 40.0
DEFAULT_KI = 2000.0
#: Longest servo/integration sub-step (s); the explicit loop is stable well beyond it with these gains.
MAX_SERVO_PERIOD = 0.001


class SimulatedRobot:
    """Rigid-body simulation of `robot` following joint references.

    Args:
        robot: a loaded `motions.robots.Robot` (its model is the controller's model).
        dt: period (s) at which `step` is called with a new reference; the servo sub-steps it at
            MAX_SERVO_PERIOD or finer.
        q0: initial joint positions (n,) rad; default the robot's rest posture. dq0: (n,) rad/s, default 0.
        kp, kd, ki: outer-loop gains (1/s^2, 1/s, 1/s^3), scalar or (n,).
        payload_mass: extra mass (kg) at the end-effector frame in the plant only (0: exact model).
        payload_offset: its centre of mass in the end-effector frame (3,) m.

    Attributes (copies): t (s), q (n,) rad, dq (n,) rad/s, tau (n,) N m of the last step.
    """

    def __init__(self, robot: Robot, dt: float = 0.001, q0=None, dq0=None, *, kp=DEFAULT_KP, kd=DEFAULT_KD,
                 ki=DEFAULT_KI, payload_mass: float = 0.0, payload_offset=(0.0, 0.0, 0.05)):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt is {dt!r}; it must be a finite number > 0 s")
        if not (np.isfinite(payload_mass) and payload_mass >= 0):
            raise ValueError(f"payload_mass is {payload_mass!r}; it must be >= 0 kg")
        n = robot.n
        self.robot = robot
        self.dt = float(dt)
        self._substeps = max(1, int(np.ceil(self.dt / MAX_SERVO_PERIOD - 1e-9)))
        self._h = self.dt / self._substeps
        self.kp = np.broadcast_to(np.asarray(kp, dtype=np.float64), (n,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=np.float64), (n,)).copy()
        self.ki = np.broadcast_to(np.asarray(ki, dtype=np.float64), (n,)).copy()
        if np.any(self.kp <= 0) or np.any(self.kd <= 0) or np.any(self.ki < 0):
            raise ValueError("gains must be kp > 0, kd > 0, ki >= 0")
        bad = np.flatnonzero(self.ki >= self.kp * self.kd)
        if bad.size:
            raise ValueError(f"joint {bad[0] + 1}: ki must be below kp * kd for a stable loop")
        self._ctrl_model = robot.model
        self._ctrl_data = robot.model.createData()
        self._plant = pin.Model(robot.model)
        if payload_mass > 0:
            frame = robot.model.frames[robot.model.getFrameId(robot.ee_frame)]
            com = frame.placement.act(np.asarray(payload_offset, dtype=np.float64))
            inertia = pin.Inertia(payload_mass, com, np.eye(3) * payload_mass * 0.05**2 * 0.4)
            self._plant.inertias[frame.parentJoint] = self._plant.inertias[frame.parentJoint] + inertia
        self._plant_data = self._plant.createData()
        self.payload_mass = float(payload_mass)
        self.effort_limit = np.asarray(robot.model.effortLimit, dtype=np.float64).copy()
        self.effort_limit[~(self.effort_limit > 0)] = np.inf
        self._neg_effort_limit = -self.effort_limit
        self.reset(q0, dq0)

    def reset(self, q0=None, dq0=None) -> None:
        """Put the arm at q0 (n,) rad with velocity dq0 (n,) rad/s, time 0, integral cleared."""
        n = self.robot.n
        q = np.array(self.robot.rest_posture if q0 is None else q0, dtype=np.float64)
        dq = np.zeros(n) if dq0 is None else np.array(dq0, dtype=np.float64)
        if q.shape != (n,) or dq.shape != (n,):
            raise ValueError(f"q0 and dq0 must have shape ({n},); got {q.shape} and {dq.shape}")
        self._q, self._dq = q, dq
        self._integral = np.zeros(n)
        self._tau = np.zeros(n)
        self._steps = 0

    def settle(self, q_hold, seconds: float = 3.0) -> None:
        """Hold the posture q_hold (n,) rad for `seconds` (s), then restart the clock at 0.

        The integral term absorbs what the controller's model does not know (the payload), so a
        run starts from rest at q_hold instead of from a sudden unbalanced load.
        """
        q_hold = np.asarray(q_hold, dtype=np.float64)
        zero = np.zeros(self.robot.n)
        for _ in range(int(round(seconds / self.dt))):
            self.step(q_hold, zero, zero)
        self._steps = 0

    @property
    def t(self) -> float:
        return self._steps * self.dt

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def dq(self) -> np.ndarray:
        return self._dq.copy()

    @property
    def tau(self) -> np.ndarray:
        return self._tau.copy()

    def step(self, q_ref, dq_ref, ddq_ref) -> tuple[np.ndarray, np.ndarray]:
        """Advance one dt following the reference (each (n,): rad, rad/s, rad/s^2).

        Returns the measured (q, dq) after the step, copies, (n,) rad and rad/s.
        """
        h = self._h
        for _ in range(self._substeps):
            q, dq = self._q, self._dq
            e = q_ref - q
            self._integral += e * h
            a_cmd = dq_ref - dq
            a_cmd *= self.kd
            a_cmd += ddq_ref
            a_cmd += self.kp * e
            a_cmd += self.ki * self._integral
            tau = pin.rnea(self._ctrl_model, self._ctrl_data, q, dq, a_cmd)
            np.minimum(tau, self.effort_limit, out=tau)     # np.clip costs 3x more per call
            np.maximum(tau, self._neg_effort_limit, out=tau)
            ddq = pin.aba(self._plant, self._plant_data, q, dq, tau)
            self._dq = dq + ddq * h
            self._q = q + self._dq * h
        self._tau = tau
        self._steps += 1
        return self._q.copy(), self._dq.copy()
