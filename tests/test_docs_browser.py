"""The API's own documentation pages work without internet: /docs (Swagger UI) and /redoc
(ReDoc) load their scripts and styles from the service (the assets ship in the installed
`fastapi-offline` package), and headless Chromium renders both with every script, style and
fetch going to the service itself. Skipped only when /usr/bin/chromium is absent; under CI a failure.
"""

from __future__ import annotations

from collections.abc import Iterator
from urllib.parse import urlsplit

import httpx
import pytest

from tests.console_support import BROWSER_MARKS, chromium_browser
from tests.server_support import ServerThread

pytestmark = [
    *BROWSER_MARKS,
    pytest.mark.timeout(120),
]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    srv = ServerThread(history_path=tmp_path_factory.mktemp("docs") / "h.sqlite3").start()
    yield srv
    srv.stop()


def test_the_pages_name_only_the_services_own_assets(server: ServerThread) -> None:
    for path, asset in (("/docs", "swagger-ui-bundle.js"), ("/redoc", "redoc.standalone.js")):
        page = httpx.get(server.base_url + path, timeout=30)
        assert page.status_code == 200, page.text[:300]
        assert "cdn." not in page.text and "https://" not in page.text.split("<body", 1)[0], page.text[:600]
        script = httpx.get(f"{server.base_url}/static-offline-docs/{asset}", timeout=30)
        assert script.status_code == 200 and len(script.content) > 100_000
        assert "javascript" in script.headers["content-type"]


@pytest.mark.parametrize("path, rendered", [
    ("/docs", ".swagger-ui h1.title"),                    # the API's title, drawn by Swagger UI
    ("/redoc", ".api-info h1"),                           # ... and by ReDoc
])
def test_chromium_renders_the_docs_offline(server: ServerThread, path: str, rendered: str) -> None:
    """Every script, style sheet and fetch the page makes goes to the service (blob: URLs are
    the page's own workers). ReDoc's footer also asks cdn.redoc.ly for its logo, an image: it is
    missing offline, and nothing else is."""
    own = urlsplit(server.base_url).netloc
    with chromium_browser() as browser:
        page = browser.new_page()
        elsewhere: list[str] = []

        def note(request) -> None:  # noqa: ANN001 - a playwright Request
            url = urlsplit(request.url)
            if url.scheme != "blob" and url.netloc != own and request.resource_type != "image":
                elsewhere.append(f"{request.resource_type} {request.url}")

        page.on("request", note)
        page.goto(server.base_url + path)
        title = page.wait_for_selector(rendered, timeout=60_000)
        assert title is not None and "icpg" in title.inner_text()
        page.close()
    assert not elsewhere, f"{path} needed other hosts than the service: {elsewhere}"
