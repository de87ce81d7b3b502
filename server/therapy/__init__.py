"""Therapy: measures and reports of a patient's sessions, off the real-time path.

Modules (import them directly; this package import is empty):

- `server.therapy.metrics`: pure numpy measures: SPARC smoothness, repetitions from the CPG
  phase, range of motion per joint, end-effector path error, peak speed.
- `server.therapy.report`: a session recording (the service's recording CSV) and its exercise
  segments -> per-exercise and session measures, PNG figures (matplotlib, Agg), an HTML page, and
  a patient's trend over sessions.
- `server.therapy.service`: `TherapyService`, the front the REST routes and the console call,
  over its parts: `patients`, `exercises`, `sessions`, `recorder`, `reports`, `segments`,
  `pages`, sharing `context`; `limits` checks a patient's limits, `views` are its answers;
  `recovery` keeps a running session's recovery points.

Live-designed exercises are built in `motions.exercises` (shapes -> Fourier motions, in a worker process).
"""
