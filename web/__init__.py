"""The therapist console: a viser 3D page that steers the CPG service.

`web.console.Console(controller, host, port, token=...)` serves the page; it talks to the service
only through `server.controller.Controller` methods, so the page and REST share one validation
path. Modules: `auth` (the login, Origin/Host checks and message limit on viser's websocket),
`scene` (floor, desired paths, trace, centre marker), `robot_view` (the robot from Pinocchio's
geometry model), `controls` (one tab's inputs, the control lock), `panels` (status line, charts,
feed and engineer panel), `feed` (the event feed), `words` (what the page says),
`state_view` (the only reader of the state), `console` (wiring and the update thread),
`static/` (the login page and the page's script and style).
"""
