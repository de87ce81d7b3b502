"""The therapist console: a viser 3D page that steers the CPG service.

`web.console.Console(controller, host, port)` serves the page; it talks to the service only
through `server.controller.Controller` methods, so the page and REST share one validation path.
Modules: `scene` (floor, desired paths, trace, centre marker), `robot_view` (the URDF robot,
moved one quaternion per joint), `controls` (the therapist's inputs and the error panel),
`panels` (live charts and indicators), `state_view` (the only reader of the state dict),
`console` (wiring and the update thread).
"""
