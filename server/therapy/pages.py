"""The pages and files of the reports: a session's report page (or the page that says it is
being made), its figures and recording file, and a patient's trend page over their reported
sessions (drawn on request by `server.therapy.report.render_patient_trend`).

Pages embed their figures by default (`inline`): one response that a client sending the token
in a header can save whole (`curl ... > report.html`), which the page's <img> requests could not
fetch. Every page goes out with `server.therapy.csp.page_headers`: a Content-Security-Policy
that lets it load nothing but its own style, images and print button, and `nosniff`.
"""

from __future__ import annotations

import base64
import html
import re
import shutil
import threading
from pathlib import Path

from server.therapy.context import FAILED, REPORTING, RUNNING, TherapyContext
from server.therapy.report.pages import with_goal
from server.validation import CommandError

#: a figure's file name (what a figure route may serve from a figures folder)
FIGURE_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,80}\.png$")


class Pages:
    """The report pages and files (see the module doc)."""

    def __init__(self, ctx: TherapyContext) -> None:
        self.ctx = ctx
        self._trend_lock = threading.Lock()     # one trend drawn at a time: same file names

    def report_html(self, session_id: int, *, inline: bool = False) -> tuple[int, str]:
        """(HTTP status, page): 200 and the report, showing the session's goal as it is now
        (`with_goal`: a goal changed after the report was made too); 202 and a page that
        reloads itself while it is being made. 409 while the session runs or when the report
        failed."""
        s = self.ctx.session(session_id)
        if s.state == RUNNING:
            raise CommandError(409, f"session {session_id} is still running: end it first",
                               {"state": s.state})
        if s.state == FAILED:
            raise CommandError(409, f"session {session_id} has no report: {s.error}",
                               {"state": s.state})
        if s.state == REPORTING:
            return 202, ('<!doctype html><html lang="en"><head><meta charset="utf-8">'
                         '<meta http-equiv="refresh" content="2"><title>Report being made</title>'
                         f"</head><body><p>The report of session {session_id} is being made; "
                         "this page reloads by itself.</p></body></html>")
        folder = self.ctx.session_dir(session_id)
        try:
            page = (folder / "report.html").read_text(encoding="utf-8")
        except OSError as exc:
            raise CommandError(409, f"session {session_id}: the report file is missing "
                                    f"({exc.strerror})", {"state": s.state}) from None
        page = with_goal(page, s.goal)      # the goal as it is now, also if changed since
        if inline:
            page = inline_figures(page, folder / "figures")
        return 200, page

    def session_figure(self, session_id: int, name: str) -> Path:
        """The PNG file `name` of the session's report (404 when there is none)."""
        self.ctx.session(session_id)
        return figure(self.ctx.session_dir(session_id) / "figures", name)

    def recording_file(self, session_id: int) -> tuple[Path, int]:
        """The session's CSV file and its size now (bytes; a running session's grows)."""
        s = self.ctx.session(session_id)
        path = self.ctx.data_dir / s.recording
        try:
            return path, path.stat().st_size
        except OSError:
            raise CommandError(404, f"session {session_id} has no recording file",
                               {"key": "id"}) from None

    def patient_report(self, patient_id: int, *, inline: bool = False) -> str:
        """A patient's page: their reported sessions' measures over time (one panel each)."""
        from server.therapy.report import SessionSummary, render_patient_trend

        p = self.ctx.patient(patient_id)
        done = [s for s in self.ctx.sessions.list(patient_id=patient_id) if s.summary]
        if not done:
            return ('<!doctype html><html lang="en"><head><meta charset="utf-8"><title>Patient '
                    f"{html.escape(p.code)}</title></head><body><h1>Patient {html.escape(p.code)}"
                    "</h1><p>No session report yet: the trend appears once a session has "
                    "ended and its report is made.</p></body></html>")
        summaries = [SessionSummary.from_dict(s.summary) for s in done]
        links = [f"../../sessions/{s.id}/report" for s in done]
        folder = self.ctx.patient_dir(patient_id) / "figures"
        try:
            with self._trend_lock:
                trend = render_patient_trend(summaries, str(folder), patient=p.code,
                                             report_links=links, img_prefix="figures/",
                                             file_name="trend.png",
                                             goals=[s.goal for s in done])
        except OSError as exc:
            self._still_there(patient_id)     # deleted while drawn: its folder went with it
            raise CommandError(503, f"the patient's page could not be drawn: {exc}",
                               {"key": "id"}) from None
        self._still_there(patient_id)
        page = trend.html
        if inline:
            page = inline_figures(page, folder)
        return page

    def _still_there(self, patient_id: int) -> None:
        """404 when the patient was deleted while its page was drawn, and no figure of it is
        left behind (the drawing may have made its folder again after the delete)."""
        try:
            self.ctx.patient(patient_id)
        except CommandError:
            shutil.rmtree(self.ctx.patient_dir(patient_id), ignore_errors=True)
            raise

    def patient_figure(self, patient_id: int, name: str) -> Path:
        """The PNG file `name` of the patient's page (404 when there is none)."""
        self.ctx.patient(patient_id)
        return figure(self.ctx.patient_dir(patient_id) / "figures", name)


def inline_figures(page: str, folder: Path) -> str:
    """The page with each `figures/NAME.png` image embedded as a data: URI (one response
    for a client that sends the token in a header, which <img> requests cannot)."""
    def embed(match: re.Match[str]) -> str:
        name = match.group(1)
        try:
            data = (folder / name).read_bytes() if FIGURE_NAME.match(name) else None
        except OSError:
            data = None
        if data is None:
            return match.group(0)
        return 'src="data:image/png;base64,' + base64.b64encode(data).decode("ascii") + '"'
    return re.sub(r'src="figures/([^"]+)"', embed, page)


def figure(folder: Path, name: str) -> Path:
    """The figure `name` in `folder`, or CommandError 404 (a name that is not a plain PNG file
    name is never looked up)."""
    path = folder / name
    if not FIGURE_NAME.match(name) or not path.is_file():
        raise CommandError(404, f"no figure {name[:80]!r}", {"key": "file"})
    return path


__all__ = ["FIGURE_NAME", "Pages", "figure", "inline_figures"]
