"""Therapy: measures and reports of a patient's sessions, off the real-time path.

Modules (import them directly; this package import is empty):

- `server.therapy.metrics`: pure numpy measures: SPARC smoothness, repetitions from the CPG
  phase, range of motion per joint, end-effector path error, peak speed.
- `server.therapy.report`: a session recording (the service's recording CSV) and its exercise
  segments -> per-exercise and session measures, PNG figures (matplotlib, Agg), an HTML page, and
  a patient's trend over sessions.

Live-designed exercises are built in `motions.exercises` (shapes -> Fourier motions, in a worker process).
"""
