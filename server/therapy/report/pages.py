"""The report's HTML pages: a session's report and a patient's trend, from Jinja2 templates.

The templates are package data, server/therapy/templates/ (`session_report.html`,
`patient_trend.html` on `report_base.html`); autoescaped, so every name, label and message is
text on the page. The numbers are formatted there; the filters below do the rest (a duration,
a time in the session, who sent a command, the joints outside the patient's range).

A session's goal can change after its report is made: its line on the page (`goal_line`) sits
between two HTML comments, so `with_goal` puts the goal as it is now on the stored page when it
is served, without making the report again.
"""

from __future__ import annotations

import datetime
import functools
import math
import re
import zoneinfo
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Mapping, Sequence

import numpy as np
from jinja2 import Environment, PackageLoader, StrictUndefined
from markupsafe import Markup, escape

from server.event_words import accepted_words, duration_text
from server.therapy.report.measures import SessionMetrics, SessionSummary
from server.therapy.csp import PRINT_SCRIPT

#: history kinds that are faults of the service (shown in red and counted on the report)
FAULT_KINDS = frozenset({"fault", "runtime_died"})
#: most history lines listed on a report (the rest are counted)
MAX_EVENT_ROWS = 300
#: the marks around a session report's goal line (`goal_line`, `with_goal`)
GOAL_START, GOAL_END = "<!--goal-->", "<!--/goal-->"
_GOAL = re.compile(re.escape(GOAL_START) + ".*?" + re.escape(GOAL_END), re.DOTALL)
#: where a report made before goals existed gets one: after its heading's line
_HEADING = re.compile(r'</h1><p class="sub">.*?</p>', re.DOTALL)


@dataclass(frozen=True)
class SessionEvent:
    """One line of the service's history during a session: ts (unix s), kind (command, hold,
    program_step, fault, ...), whether it took effect, who (client), the service's message, and
    what was asked (request) and led to (new), JSON-like."""

    ts: float
    kind: str
    accepted: bool
    client: str
    message: str
    request: Mapping[str, object] = dataclass_field(default_factory=dict)
    new: Mapping[str, object] = dataclass_field(default_factory=dict)

    @property
    def is_fault(self) -> bool:
        return self.kind in FAULT_KINDS

    @property
    def details(self) -> str:
        """What it did in words (the console's feed says the same), or why it was refused."""
        if not self.accepted or self.is_fault:
            return self.message
        return accepted_words(self.kind, self.request, self.new, self.message)


def times_words(count: int) -> str:
    """"once", "twice", "3 times"."""
    return {1: "once", 2: "twice"}.get(int(count), f"{int(count)} times")


def local_time(unix_s: float, time_zone: str | None = None) -> str:
    """A date and time as a report prints it, in `time_zone` (an IANA name; None: the host's
    local zone) with the zone's abbreviation: "2026-12-16 09:30 CET"."""
    zone = zoneinfo.ZoneInfo(time_zone) if time_zone else None
    when = datetime.datetime.fromtimestamp(unix_s, zone) if zone else \
        datetime.datetime.fromtimestamp(unix_s).astimezone()
    return when.strftime("%Y-%m-%d %H:%M %Z")


def _clock(seconds: float) -> str:
    """A time from the session's start, "m:ss.s" (0 before it)."""
    seconds = max(0.0, seconds)
    return f"{int(seconds // 60)}:{seconds % 60:04.1f}"


def who_words(client: str) -> str:
    """Who sent a command, without the address ("console Ann from 127.0.0.1:5000" -> "console Ann")."""
    return client.split(" from ")[0] if client else ""


def _joint_numbers(mask: np.ndarray) -> list[int]:
    """The joints (numbered from 1) where the (n,) bool mask is true."""
    return [int(j) + 1 for j in np.flatnonzero(mask)]


def _measure(value: float | None, fmt: str, scale: float = 1.0) -> str:
    """A measure times `scale` printed with the %-format `fmt`, or "-" when there is none (a
    session without an exercise has no path error, speed or range to show)."""
    if value is None or not math.isfinite(float(value)):
        return "-"
    return fmt % (float(value) * scale)


def _mean(values: np.ndarray) -> float:
    """The mean of an array (a range of motion's shares, averaged over the joints)."""
    return float(np.mean(values))


def goal_line(goal: str | None) -> Markup:
    """A session report's goal line, HTML between GOAL_START and GOAL_END: `<p class="goal">Goal:
    ...</p>` with the goal escaped (a goal is text, never markup), only the marks when there is
    no goal."""
    inner = Markup('<p class="goal"><b>Goal:</b> {}</p>').format(goal) if goal else Markup("")
    return Markup(GOAL_START) + inner + Markup(GOAL_END)


def with_goal(page: str, goal: str | None) -> str:
    """The report `page` with `goal` (None: none) as its goal line: in place of the one between
    the marks, or after the heading's line of a page made before goals (unchanged without
    either)."""
    line = str(goal_line(goal))
    if _GOAL.search(page):
        return _GOAL.sub(lambda _: line, page, count=1)
    return _HEADING.sub(lambda m: m.group(0) + line, page, count=1)


@functools.cache
def _environment() -> Environment:
    """The templates' environment, built once: autoescaped, an unknown name an error."""
    env = Environment(loader=PackageLoader("server.therapy", "templates"), autoescape=True,
                      undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters.update(duration=duration_text, clock=_clock, who=who_words, joint_numbers=_joint_numbers,
                       mean=_mean, measure=_measure, times=times_words)
    env.tests["finite"] = math.isfinite
    env.globals.update(print_script=PRINT_SCRIPT, goal_line=goal_line)
    return env


def session_page(sm: SessionMetrics, figures: Sequence[Mapping[str, str]], events: Sequence[SessionEvent], *,
                 title: str, patient: str, label: str, csv_href: str, img_prefix: str,
                 started: float | None, clinic: str = "", therapist: str = "",
                 goal: str | None = None) -> str:
    """A session's report page (complete HTML, UTF-8 text).

    sm: the session's measures. figures: per exercise, the PNG file name of each figure kind
    ("joints", "path", "speed"), shown as img_prefix + name. events: the history during the
    session, listed with their time from `started` (unix s; default the first event's).
    csv_href: the link to the recording CSV. goal: the session's goal, under the heading's line
    (`goal_line`; None: only its marks).
    """
    t0 = started if started is not None else (events[0].ts if events else 0.0)
    # a long session's table is cut, never its faults: the faults card points at them
    rows = list(events[:MAX_EVENT_ROWS]) + [e for e in events[MAX_EVENT_ROWS:] if e.is_fault]
    return _environment().get_template("session_report.html").render(
        sm=sm, figures=figures, events=list(events), rows=rows,
        faults=sum(e.is_fault for e in events), t0=t0,
        max_rows=MAX_EVENT_ROWS, title=title, patient=patient, label=label, csv_href=csv_href,
        clinic=clinic, therapist=therapist, goal=goal,
        img_prefix=img_prefix)


def trend_page(summaries: Sequence[SessionSummary], figure_src: str, *, patient: str,
               report_links: Sequence[str] | None,
               goals: Sequence[str | None] | None = None) -> str:
    """A patient's page (complete HTML): the trend figure at `figure_src` and a table of the
    sessions (oldest first), each linked to its report when `report_links` (one per session),
    with each one's goal when `goals` (one per session, None for none) has any."""
    return _environment().get_template("patient_trend.html").render(
        summaries=list(summaries), figure_src=figure_src, report_links=report_links,
        goals=list(goals) if goals is not None else [None] * len(summaries),
        heading=f"Patient {patient}" if patient else "Patient")
