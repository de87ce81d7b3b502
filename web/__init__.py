"""The therapist console: a viser 3D page that steers the CPG service.

`web.console.Console(controller, host, port)` serves the page; it talks to the service only
through `server.controller.Controller` methods, so the page and REST share one validation path.
Modules: `scene` (robot, traces, paths, markers), `controls` (the therapist's inputs),
`panels` (live plots and indicators), `console` (wiring and the update thread).
"""
