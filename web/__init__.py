"""The therapist console: a viser 3D page that steers the CPG service.

`web.console.Console(controller, host, port, token=...)` serves the page; it talks to the service
only through `server.controller.Controller` methods, so the page and REST share one validation
path. Modules:

- the door: `auth` (the login, Origin/Host checks and message limit on viser's websocket),
  `viser_hooks` (the one place that reaches into viser's internals);
- the shared page: `scene` (floor, desired paths, trace, centre marker), `robot_view` (the robot
  from Pinocchio's geometry model), `panels` (status line, charts, feed and engineer panel),
  `feed` (the event feed), `library_view` (the motions' paths and list, the paper's program);
- each tab: `controls` (the tab's inputs), `periods` (periods typed and shown), `control_lock`
  and `handover` (one tab holds control, handed over on request), `widgets` (small GUI helpers);
- the therapy panel: `therapy_panel` (a tab's three folders: `therapy_patients`,
  `therapy_session`, `therapy_design`, sharing `therapy_tab`), `therapy_hub` (the records, read
  in one thread), `therapy_form` (the forms read), `therapy_reports` (the report pages and links);
- `words` (what the page says), `state_view` (the only reader of the state), `console` (wiring)
  and `console_thread` (the update thread), `static/` (the login page and the page's script
  and style).
"""
