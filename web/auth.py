"""The console's front door: who may open its websocket, and how big a message may be.

viser serves the page and its websocket from one `websockets` server. `ConsoleGate` sits in that
server's opening handshake (`process_request`) and its message limit (`max_size`):

- the websocket upgrade is refused (403) unless its `Host` names this machine by an IP literal,
  `localhost`, or a host of `allowed_origins`, and its `Origin` is the page's own origin (or one
  of `allowed_origins`): another web page open in the therapist's browser, or a DNS-rebinding
  name, cannot drive the robot;
- with a token set, the upgrade also needs the session cookie that `GET /icpg/login` (with
  `Authorization: Bearer <token>`) hands out; without it the page shows only the login form, and
  the websocket is refused (401);
- a message larger than `max_message_bytes` closes the connection (code 1009) before it is parsed;
- `/icpg/report/session/<id>`, `/icpg/report/session/<id>/recording.csv` and
  `/icpg/report/patient/<id>` (ids: 1 to 12 digits) are answered by the `reports` callback
  (`ReportPage`), run in a thread, behind the same login cookie (401 without it): the therapy
  reports, which a link cannot fetch from the REST API (that needs a bearer header).

Every refusal is reported to `on_refusal(client, status_code, message, request)` so the service's
history and the console's feed show it. `web.viser_hooks.guard_viser(gate)` installs the gate into
the websocket server a `viser.ViserServer` starts.
"""

from __future__ import annotations

import asyncio
import gzip
import hmac
import http
import ipaddress
import logging
import re
import secrets
import threading
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from http.cookies import SimpleCookie
from importlib import resources
from pathlib import Path
from urllib.parse import unquote, urlsplit

from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from server.therapy.csp import page_headers
from web.file_download import FileSender

log = logging.getLogger(__name__)

#: Most login sessions kept; the oldest is forgotten beyond this.
MAX_SESSIONS = 1000
#: Longest name a user may give at login (characters).
MAX_NAME_CHARS = 40
#: A wrong token is answered after this delay (s), which slows guessing.
WRONG_TOKEN_DELAY_S = 0.5
#: The page title.
PAGE_TITLE = "icpg console"
#: Paths the gate answers itself (everything else goes to viser).
LOGIN_PATH = "/icpg/login"
ALIVE_PATH = "/icpg/alive"
STATIC_PREFIX = "/icpg/static/"
REPORT_PREFIX = "/icpg/report/"
#: request headers a client sends once: a request with two of one (two Hosts: which one was
#: checked?) is refused with 400 before anything reads them
SINGLETON_HEADERS = ("Host", "Origin", "Authorization", "Cookie", "Content-Length",
                     "Accept-Encoding", "X-Icpg-Name", "Sec-WebSocket-Key")
#: A report path: what (session, patient, recording) and the id, 1 to 12 digits.
_REPORT_PATH = re.compile(r"^/icpg/report/(?:(session|patient)/([0-9]{1,12})|"
                          r"session/([0-9]{1,12})/(recording)\.csv)$")

#: What a refusal records of the request: {"path": the path without its query, "origin": the
#: Origin header or None}.
RefusedRequest = dict[str, str | None]
#: on_refusal(client, status_code, message, request)
RefusalSink = Callable[[str, int, str, RefusedRequest], None]
#: viser's own HTTP answer to a request (its `process_request`): a response, or None to go on
#: with the websocket handshake.
ViserHttp = Callable[[ServerConnection, Request], Response | None]
#: The gate's `process_request`: the same, as a coroutine function.
GatedHttp = Callable[[ServerConnection, Request], Awaitable[Response | None]]


@dataclass(frozen=True)
class ReportPage:
    """What the `reports` callback answers: an HTTP status, the body and its content type
    (a file name makes it a download); or, with `file`, the first `file_size` bytes of that
    file as the body, sent from disk (`web.file_download`: any length, constant memory)."""

    status: int
    body: bytes
    content_type: str = "text/html; charset=utf-8"
    file_name: str | None = None
    file: Path | None = None
    file_size: int = 0


#: reports(kind, id) -> ReportPage; kind is "session", "patient" or "recording".
ReportSource = Callable[[str, int], ReportPage]


@dataclass(frozen=True)
class Visitor:
    """Who opened a websocket: the name given at login ("" without a token) and ip:port."""

    name: str
    address: str


def _static(name: str) -> bytes:
    return resources.files("web").joinpath("static", name).read_bytes()


def clean_name(raw: str) -> str:
    """A login name as shown to others: printable, no markup characters, at most MAX_NAME_CHARS."""
    kept = "".join(ch for ch in raw if ch.isprintable() and ch not in "<>&*_`[]\\|#")
    return " ".join(kept.split())[:MAX_NAME_CHARS]


def _host_is_local_name(hostname: str, allowed_hosts: set[str]) -> bool:
    """An IP literal, localhost, or a host the settings allow (`name`, `*.domain`, `*`): other
    DNS names could be rebound to this machine by a foreign page."""
    if hostname == "localhost" or hostname in allowed_hosts or "*" in allowed_hosts:
        return True
    if any(h.startswith("*.") and hostname.endswith(h[1:]) for h in allowed_hosts):
        return True
    try:
        ipaddress.ip_address(hostname.strip("[]"))
    except ValueError:
        return False
    return True


class ConsoleGate:
    """The checks of the console's HTTP requests and websocket handshakes.

    Args:
        token: the service's token (`ICPG_TOKEN`), or None for no login.
        allowed_origins: extra page origins allowed to open the websocket, e.g.
            "https://console.clinic.example" behind a proxy; the page's own origin always is.
        allowed_hosts: host names the console answers websockets to besides IP literals,
            localhost and the hosts of `allowed_origins` (`*.domain` for subdomains, `*` any).
        max_message_bytes: largest message a browser may send over the websocket (bytes).
        on_refusal: called with (client, status_code, message, request) for every refusal.
        cookie_name: name of the session cookie (one per console port: cookies ignore ports).
        reports: answers the report paths (see the module doc), or None (they answer 404);
            it may be set after construction.
    """

    def __init__(self, token: str | None, *, allowed_origins: list[str] | tuple[str, ...] = (),
                 allowed_hosts: list[str] | tuple[str, ...] = (), max_message_bytes: int = 65536, on_refusal: RefusalSink | None = None,
                 cookie_name: str = "icpg_console", reports: ReportSource | None = None) -> None:
        if max_message_bytes < 1024:
            raise ValueError(f"max_message_bytes must be >= 1024, got {max_message_bytes}")
        self.token = token or None
        self.allowed_origins = {o.rstrip("/") for o in allowed_origins}
        self.allowed_hosts = ({urlsplit(o).hostname or "" for o in self.allowed_origins}
                              | {h.lower() for h in allowed_hosts}) - {""}
        self.max_message_bytes = int(max_message_bytes)
        self.cookie_name = cookie_name
        self._on_refusal = on_refusal
        self._sessions: OrderedDict[str, str] = OrderedDict()  # session id -> name
        self._admitted: dict[int, Visitor] = {}  # id(connection) -> visitor, while open
        self._lock = threading.Lock()
        self._index: bytes | None = None
        self.reports = reports
        self.files = FileSender()

    # -- sessions -----------------------------------------------------------------------
    def login(self, token: str, name: str) -> str | None:
        """A new session id when `token` is right, else None."""
        if self.token is None or not hmac.compare_digest(token.encode(), self.token.encode()):
            return None
        sid = secrets.token_urlsafe(24)
        with self._lock:
            self._sessions[sid] = clean_name(name) or "someone"
            while len(self._sessions) > MAX_SESSIONS:
                self._sessions.popitem(last=False)
        return sid

    def session_name(self, headers: Headers) -> str | None:
        """The name of the session whose cookie `headers` carry, or None."""
        cookie = SimpleCookie()
        for raw in headers.get_all("Cookie"):
            try:
                cookie.load(raw)
            except Exception:  # noqa: BLE001 - a malformed cookie is no session
                continue
        morsel = cookie.get(self.cookie_name)
        if morsel is None:
            return None
        with self._lock:
            return self._sessions.get(morsel.value)

    def claim(self, connection: ServerConnection) -> Visitor | None:
        """Who opened `connection` (a websockets ServerConnection the gate admitted); asked once
        per connection, when the console builds its tab."""
        with self._lock:
            return self._admitted.pop(id(connection), None)

    # -- handshake ------------------------------------------------------------------------
    def _refuse(self, address: str, status: int, message: str, request: Request) -> Response:
        if self._on_refusal is not None:
            try:
                self._on_refusal(f"console from {address}", status, message,
                                 {"path": request.path.partition("?")[0],
                                  "origin": ", ".join(request.headers.get_all("Origin")) or None})
            except Exception:  # noqa: BLE001 - a failing recorder must not open the door
                log.exception("could not record a console refusal")
        body = (message + "\n").encode()
        return Response(status, http.HTTPStatus(status).phrase,
                        Headers({"Content-Type": "text/plain; charset=utf-8",
                                 "Content-Length": str(len(body)), "Cache-Control": "no-store",
                                 "X-Content-Type-Options": "nosniff"}),
                        body)

    def check_websocket(self, request: Request, address: str) -> tuple[Response | None, Visitor]:
        """(a refusal, or None to admit; the visitor) for a websocket upgrade request."""
        host = request.headers.get("Host", "")
        try:
            hostname = urlsplit(f"http://{host}").hostname or ""
        except ValueError:
            hostname = ""
        origin = (request.headers.get("Origin") or "").rstrip("/")
        if not _host_is_local_name(hostname, self.allowed_hosts):
            return self._refuse(address, 403, f"host {host!r} is not allowed (DNS rebinding?)", request), \
                Visitor("", address)
        if origin != f"http://{host}" and origin != f"https://{host}" \
                and origin not in self.allowed_origins:
            return self._refuse(address, 403, f"websocket from origin {origin or 'none'} refused "
                                "(only the console's own page may connect)", request), \
                Visitor("", address)
        name = ""
        if self.token is not None:
            found = self.session_name(request.headers)
            if found is None:
                return self._refuse(address, 401, "websocket without a login refused",
                                    request), Visitor("", address)
            name = found
        return None, Visitor(name, address)

    def wrap(self, viser_http: ViserHttp | None) -> GatedHttp:
        """viser's `process_request`, behind the gate (a coroutine function)."""

        async def process_request(connection: ServerConnection, request: Request
                                  ) -> Response | None:
            remote = connection.remote_address or ("?", 0)
            address = f"{remote[0]}:{remote[1]}"
            path = request.path.partition("?")[0]
            for name in SINGLETON_HEADERS:
                if len(request.headers.get_all(name)) > 1:
                    return self._refuse(address, 400, f"more than one {name} header", request)
            # any request that asks for a websocket at all is checked (not only the exact
            # spelling viser looks for); everything else gets an HTTP answer, never a handshake
            if "websocket" in ",".join(request.headers.get_all("Upgrade")).lower():
                refusal, visitor = self.check_websocket(request, address)
                if refusal is None:
                    with self._lock:
                        self._admitted[id(connection)] = visitor
                        while len(self._admitted) > MAX_SESSIONS:  # handshakes never claimed
                            self._admitted.pop(next(iter(self._admitted)))
                return refusal
            if path == LOGIN_PATH:
                return await self._login_response(request, address)
            if path == ALIVE_PATH:
                ok = self.token is None or self.session_name(request.headers) is not None
                return _response(200 if ok else 401, b"ok\n" if ok else b"login\n", "text/plain")
            if path.startswith(STATIC_PREFIX):
                return self._static_response(path[len(STATIC_PREFIX):])
            if path.startswith(REPORT_PREFIX):
                return await self._report_response(connection, request, path, address)
            if path in ("/", "/index.html"):
                if self.token is not None and self.session_name(request.headers) is None:
                    return _response(200, _static("login.html"), "text/html; charset=utf-8")
                return _response(200, self.index_html(), "text/html; charset=utf-8",
                                 gzip_ok="gzip" in request.headers.get("Accept-Encoding", ""))
            return viser_http(connection, request) if viser_http is not None else None

        return process_request

    async def _login_response(self, request: Request, address: str) -> Response:
        if self.token is None:
            return _response(204, b"", "text/plain")
        scheme, _, given = request.headers.get("Authorization", "").partition(" ")
        name = unquote(request.headers.get("X-Icpg-Name", ""))
        sid = self.login(given.strip(), name) if scheme.lower() == "bearer" else None
        if sid is None:
            await asyncio.sleep(WRONG_TOKEN_DELAY_S)
            return self._refuse(address, 401, "login with a wrong token", request)
        log.info("console login: %s from %s", clean_name(name) or "someone", address)
        response = _response(204, b"", "text/plain")
        response.headers["Set-Cookie"] = (f"{self.cookie_name}={sid}; Path=/; HttpOnly; "
                                          "SameSite=Strict")
        return response

    async def _report_response(self, connection: ServerConnection, request: Request, path: str,
                               address: str) -> Response:
        """A report page from `reports`, with the login cookie when a token is set; a file's
        body is sent by `files` on the connection (503 when it cannot be now)."""
        if self.token is not None and self.session_name(request.headers) is None:
            return self._refuse(address, 401, "report without a login refused", request)
        match = _REPORT_PATH.match(path)
        if match is None or self.reports is None:
            return _response(404, b"not found\n", "text/plain")
        kind = match.group(1) or match.group(4)
        ident = int(match.group(2) or match.group(3))
        try:
            page = await asyncio.to_thread(self.reports, kind, ident)
        except Exception:  # noqa: BLE001 - a failing report source is the service's 503
            log.exception("console: report %s %d failed", kind, ident)
            return _response(503, b"the report could not be read; try again\n", "text/plain")
        headers = page_headers(inline=True)                  # the console's pages embed their figures
        if page.file_name:
            headers["Content-Disposition"] = f'attachment; filename="{page.file_name}"'
        if page.file is None:
            response = _response(page.status, page.body, page.content_type)
            response.headers.update(headers)
            return response
        head = Response(page.status, http.HTTPStatus(page.status).phrase, Headers({
            "Content-Type": page.content_type, "Cache-Control": "no-store",
            "Content-Length": str(page.file_size), "Connection": "close", **headers}), b"")
        if self.files.send(connection, head.serialize(), page.file, page.file_size):
            return head                    # not sent: the connection is the sender's now
        return _response(503, b"the file cannot be sent now (a few downloads at a time); "
                              b"try again in a moment\n", "text/plain")

    def _static_response(self, name: str) -> Response:
        types = {".js": "application/javascript", ".css": "text/css; charset=utf-8"}
        suffix = Path(name).suffix
        if "/" in name or name.startswith(".") or suffix not in types:
            return _response(404, b"not found\n", "text/plain")
        try:
            return _response(200, _static(name), types[suffix])
        except (FileNotFoundError, IsADirectoryError):
            return _response(404, b"not found\n", "text/plain")

    def index_html(self) -> bytes:
        """viser's page with the console's title, style and script."""
        if self._index is None:
            import viser

            page = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text()
            head = (f'<link rel="stylesheet" href="{STATIC_PREFIX}console.css" />'
                    f'<script src="{STATIC_PREFIX}console.js"></script>')
            if "<title>Viser</title>" not in page or "<head>" not in page:
                raise RuntimeError("viser's index.html changed: cannot set the console's title")
            page = page.replace("<title>Viser</title>", f"<title>{PAGE_TITLE}</title>", 1)
            page = page.replace("<head>", "<head>" + head, 1)
            self._index = page.encode()
        return self._index


def _response(status: int, body: bytes, content_type: str, *, gzip_ok: bool = False) -> Response:
    headers = {"Content-Type": content_type, "Cache-Control": "no-store",
               "X-Content-Type-Options": "nosniff"}
    if gzip_ok:
        body = gzip.compress(body, compresslevel=5, mtime=0)
        headers["Content-Encoding"] = "gzip"
    headers["Content-Length"] = str(len(body))
    return Response(status, http.HTTPStatus(status).phrase, Headers(headers), body)

