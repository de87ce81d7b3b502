"""A session report as a clinic keeps it: served with its real headers (Content-Security-Policy
and all), headless Chromium prints it compactly (A4, the print stylesheet: two exercises on two
pages, four without it) and its "Print / save as PDF" button runs (the one script the CSP allows,
by its hash), with no CSP violation. Skipped only when /usr/bin/chromium is absent.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from server.therapy.csp import page_headers
from server.therapy.pages import inline_figures
from server.therapy.report import ExerciseSegment, read_recording, render_session_report
from tests.console_support import BROWSER_MARKS, chromium_browser
from tests.test_therapy_report import LIB, ROBOT, _patient, _session_csv

pytestmark = [
    *BROWSER_MARKS,
    pytest.mark.timeout(120),
]


@pytest.fixture(scope="module")
def report_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The synthetic two-exercise session's report, figures embedded, served on loopback with
    `page_headers(inline=True)` as the REST route and the console send it."""
    out = tmp_path_factory.mktemp("print")
    (out / "recording.csv").write_text(_session_csv())
    segments = [ExerciseSegment("Circle 10 cm, horizontal", 2.0, 22.0,
                                LIB.get("horizontal_circle").task_path(6.0), settle_s=1.0),
                ExerciseSegment("Reach forward 20 cm", 24.0, 43.5,
                                LIB.get("forward_line").task_path(5.0), settle_s=1.0)]
    report = render_session_report(read_recording(out / "recording.csv"), segments, _patient(),
                                   ROBOT, str(out / "figures"), patient="P-017",
                                   label="2026-12-16", img_prefix="figures/")
    body = inline_figures(report.html, out / "figures").encode("utf-8")
    assert body.count(b"data:image/png;base64,") == 6

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            for name, value in page_headers(inline=True).items():
                self.send_header(name, value)
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/report"
    server.shutdown()


def test_the_report_prints_compactly_and_its_print_button_runs(report_url: str) -> None:
    with chromium_browser() as browser:
        page = browser.new_page()
        violations: list[str] = []
        page.on("console", lambda m: violations.append(m.text)
                if "Content Security Policy" in m.text else None)
        page.add_init_script("window.__printed = 0; window.print = () => { window.__printed += 1; };")
        page.goto(report_url)
        page.click("#print")
        assert page.evaluate("window.__printed") == 1
        pdf = page.pdf(format="A4")
        page.close()
    assert not violations, violations
    pages = len(re.findall(rb"/Type\s*/Page[^s]", pdf))
    assert 1 <= pages <= 2, f"{pages} A4 pages for two exercises"
    Path("artifacts").mkdir(exist_ok=True)
    Path("artifacts/report-print.pdf").write_bytes(pdf)
