"""The therapy reports the console serves itself, and the links to them.

`report_page(service, kind, id, command_error)` answers the gate's report paths
(`/icpg/report/...`, behind the login cookie: see `web.auth`) with the therapy service's own pages;
`report_links(...)` is the HTML line of links a tab's Session folder shows. Both are written by
Jinja2 with autoescape on, so a patient's code or a message never becomes markup.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

import jinja2

from server.therapy.downloads import recording_download
from web.auth import ReportPage

if TYPE_CHECKING:
    from server.therapy.service import TherapyService

REPORT_LINK_PATTERN = "/icpg/report/{kind}/{id}"

_HTML = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
#: A short page: a title and one paragraph; `refresh` reloads it every 2 s (while the service starts).
MESSAGE_PAGE = _HTML.from_string(
    '<!doctype html><html lang="en"><head><meta charset="utf-8">'
    '{% if refresh %}<meta http-equiv="refresh" content="2">{% endif %}'
    "<title>{{ title }}</title></head><body><p>{{ text }}</p></body></html>")
#: The links of a Session folder, side by side; each opens its page in a new browser tab.
REPORT_LINKS = _HTML.from_string(
    '<p style="margin:0.3em 0">{% for link in links %}{% if not loop.first %} &nbsp;·&nbsp; '
    '{% endif %}<a href="{{ link.href }}" target="_blank" rel="noopener" '
    'data-icpg-link="{{ link.kind }}">{{ link.text }}</a>{% endfor %}</p>')


def report_page(service: TherapyService | None, kind: str, ident: int,
                command_error: tuple[type[Exception], ...]) -> ReportPage:
    """A report page for the console's gate (`web.auth.ReportPage`): kind "session" (the
    session's report, figures inline), "recording" (its CSV file, as far as it is written,
    sent from disk whatever its length) or "patient" (the patient's
    progress). Links inside point to the console's own report paths. A refusal of the service
    is its status with the message as a short page; 503 while the service starts."""
    if service is None or not getattr(service, "started", False):
        return message_page(503, "The patient records are starting",
                            "The patient records are starting; this page reloads by itself.",
                            refresh=True)
    try:
        if kind == "session":
            status, page = service.report_html(ident, inline=True)
            page = page.replace('href="recording.csv"',
                                f'href="/icpg/report/session/{ident}/recording.csv"')
            return ReportPage(status, page.encode("utf-8"))
        if kind == "patient":
            page = service.patient_report(ident, inline=True)
            page = re.sub(r'href="\.\./\.\./sessions/([0-9]+)/report"',
                          r'href="/icpg/report/session/\1"', page)
            return ReportPage(200, page.encode("utf-8"))
        if kind == "recording":            # sent from disk, any length (web.file_download)
            path, size = recording_download(service, ident)
            return ReportPage(200, b"", "text/csv; charset=utf-8",
                              file_name=f"session-{ident}-recording.csv", file=path, file_size=size)
    except command_error as exc:
        status = int(getattr(exc, "status_code", 503))   # a StorageError: the database failed
        return message_page(status, "Not available", getattr(exc, "message", str(exc)))
    return message_page(404, "Not found", f"no report of kind {kind!r}")


def message_page(status: int, title: str, text: str, refresh: bool = False) -> ReportPage:
    """A short HTML page saying `text` under `title`, answered with `status`."""
    page = MESSAGE_PAGE.render(title=title, text=text, refresh=refresh)
    return ReportPage(status, page.encode("utf-8"))


def report_links(links: Sequence[tuple[str, int, str]]) -> str:
    """The HTML line of (kind, id, text) links: kind "session" or "patient", the record's id."""
    return REPORT_LINKS.render(links=[
        {"href": REPORT_LINK_PATTERN.format(kind=kind, id=int(ident)), "kind": kind, "text": text}
        for kind, ident, text in links])
