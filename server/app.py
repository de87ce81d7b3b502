"""The FastAPI application around a `Controller` (which the caller starts and stops) and a
`TherapyService` (which the app's lifespan starts and stops), and the uvicorn server that
serves it. `icpg serve` (`icpg.serve`) builds both services and passes them in."""

from __future__ import annotations

import contextlib
import logging
import socket
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from typing import TYPE_CHECKING

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi_offline import FastAPIOffline
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.config import Settings
from server.controller import CommandError, Controller
from server.records import JSONValue
from server.routes import commands, schemas, status
from server.routes import therapy as therapy_routes
from server.routes.deps import client_id, kind_of_path, require_token
from server.security import (MAX_HEADER_BYTES, STATE_CHANGING, BodyGuard, ConnectionLimits,
                             HeaderGuard, HostGuard, OriginGuard, RefusalRecorder, SafeJSONResponse,
                             capped_protocol, connection_cap, install_flood_filters,
                             safe_jsonable, safe_text, served_hosts, stalling_websocket_protocol)
from server.storage import StorageError
from server.therapy.service import TherapyService
from server.ws import StreamHub
from server.ws import router as ws_router

if TYPE_CHECKING:
    import uvicorn

log = logging.getLogger(__name__)

#: most validation errors answered (and stored) for one body
_MAX_ERRORS = 5
#: most path elements of an error's location echoed
ECHO_LOC = 8


def _refusal(description: str) -> dict[str, object]:
    return {"model": schemas.Error, "description": description}


#: what the guards of `server.security` answer before any route runs (OpenAPI), and the 422
#: of a request the route could not read (FastAPI's own 422 schema replaced: see
#: `_validation_error`)
_GUARD_READ: dict[int | str, dict[str, object]] = {
    422: {"model": schemas.InvalidRequest,
          "description": "the request could not be read: the first error in words, every error listed"},
    400: _refusal("the Host header names no host this server serves (ICPG_ALLOWED_HOSTS)"),
    413: _refusal("request body over ICPG_MAX_BODY_BYTES"),
    431: _refusal("request target and headers too large"),
}
_GUARD_WRITE: dict[int | str, dict[str, object]] = {
    **_GUARD_READ,
    403: _refusal("a foreign Origin (not listed in ICPG_CORS_ORIGINS)"),
    408: _refusal("the body did not arrive in time"),
    415: _refusal("a body without Content-Type: application/json"),
}


def _clean_errors(errors: Sequence[Mapping[str, object]]) -> list[dict[str, JSONValue]]:
    """Pydantic errors made JSON-safe and bounded: at most _MAX_ERRORS, each echoed input cut
    by `server.security.safe_jsonable` (a NaN, a lone surrogate or a huge value would otherwise
    fail to serialise or be echoed whole)."""
    out = []
    for err in errors[:_MAX_ERRORS]:
        item: dict[str, JSONValue] = {
            "type": safe_text(str(err.get("type")), 60),
            "loc": [safe_jsonable(p) for p in list(err.get("loc", ()))[:ECHO_LOC]],
            "msg": safe_text(str(err.get("msg", "")))}
        if "input" in err:
            item["input"] = safe_jsonable(err["input"])
        out.append(item)
    return out


def _lifespan(therapy: TherapyService
              ) -> Callable[[FastAPI], contextlib.AbstractAsyncContextManager[None]]:
    """The app's lifespan: `therapy` started when the server starts serving (in a worker
    thread: it reads the database), stopped when it shuts down."""
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        try:
            await run_in_threadpool(therapy.start)
        except Exception:  # noqa: BLE001 - the rest of the service runs; therapy says 503
            log.exception("therapy: the service did not start; its calls answer 503")
        try:
            yield
        finally:
            await run_in_threadpool(therapy.stop)
    return lifespan


def create_app(controller: Controller, therapy: TherapyService) -> FastAPI:
    """Build the app around `controller` (started and stopped by the caller) and `therapy`
    (started and stopped by the app's lifespan). Routes: see `server.routes`; websocket:
    `server.ws`."""
    # /docs and /redoc load Swagger UI and ReDoc from the installed package, not a CDN: a
    # clinic's network often has no internet, and the service binds to loopback by default
    app = FastAPIOffline(
        lifespan=_lifespan(therapy),
        default_response_class=SafeJSONResponse,
        title="icpg",
        version="0.1.0",
        summary="Integrated programmable CPG with bounded output: safe cyclic joint references.",
        description=(
            "REST commands and a websocket stream of joint references (rad, rad/s, rad/s^2) "
            "from a CPG that runs at a fixed rate. The server enforces the joint limits and "
            "T_min; when `ICPG_TOKEN` is set, state-changing calls need "
            "`Authorization: Bearer <token>`. Stream: `WS /ws/reference?rate=100`."),
    )
    app.state.controller = controller
    app.state.therapy = therapy
    app.state.stream_hub = StreamHub(controller)   # one sender per stream rate (server.stream)
    app.state.stream_clients = set()

    settings = controller.settings
    origins = settings.cors_origins
    # added innermost first; a request meets: header size, Host, CORS, Origin, body, routes
    recorder = RefusalRecorder(controller, settings.token)
    app.add_middleware(BodyGuard, max_bytes=settings.max_body_bytes, refuser=recorder)
    app.add_middleware(OriginGuard, listed=origins, refuser=recorder)
    if origins:
        app.add_middleware(CORSMiddleware, allow_origins=origins, allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type", "X-ICPG-Client"])
    app.add_middleware(HostGuard, allowed=served_hosts(settings.host, settings.allowed_hosts),
                       refuser=recorder)
    app.add_middleware(HeaderGuard, max_bytes=MAX_HEADER_BYTES)

    @app.exception_handler(CommandError)
    async def _command_error(request: Request, exc: CommandError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status_code == 401 else None
        facts = safe_jsonable({k: v for k, v in exc.detail.items() if k != "detail"})
        body = {"detail": safe_text(exc.message, 4 * 1024), **facts}
        return SafeJSONResponse(body, status_code=exc.status_code, headers=headers)

    @app.exception_handler(StorageError)
    async def _storage_error(request: Request, exc: StorageError) -> JSONResponse:
        # the database failed (e.g. PostgreSQL down) under a route: nothing was done
        return await _command_error(request, CommandError(503, f"not done: {exc}",
                                                          {"storage": "unavailable"}))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _clean_errors(exc.errors())
        first = errors[0] if errors else {}
        loc = first.get("loc")
        loc = loc if isinstance(loc, list) else []
        # the field as the caller names it: without FastAPI's "body"/"query"/"path" prefix
        if len(loc) > 1 and loc[0] in ("body", "query", "path", "header"):
            loc = loc[1:]
        field = ".".join(str(p) for p in loc) or "body"
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        line = safe_text(f"{field}: {first.get('msg', 'invalid request')}{more}")
        if request.method in STATE_CHANGING:
            # the body is parsed before the route's dependencies run: check the token first,
            # so a caller without it learns nothing about the body
            try:
                require_token(request, controller, client_id(request))
            except CommandError as auth_error:
                return await _command_error(request, auth_error)
            controller.refuse(kind_of_path(request.url.path), client=client_id(request),
                              status_code=422, message=line, request={"errors": errors})
        # the shape of every other refusal: one line in `detail`, the facts beside it
        return SafeJSONResponse({"detail": line, "field": field, "errors": errors}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code != 400:
            return SafeJSONResponse({"detail": safe_jsonable(exc.detail)}, status_code=exc.status_code,
                                    headers=getattr(exc, "headers", None))
        # FastAPI answers 400 for a body it cannot decode (not UTF-8): that is malformed input
        # like any other, so it is a 422 and a recorded refusal
        errors = [{"type": "body_decode", "loc": ["body"], "msg": safe_text(str(exc.detail))}]
        return await _validation_error(request, RequestValidationError(errors))

    app.include_router(status.router, responses=_GUARD_READ)
    app.include_router(commands.router, responses=_GUARD_WRITE)
    app.include_router(commands.read_router, responses=_GUARD_READ)
    app.include_router(therapy_routes.router, responses=_GUARD_WRITE)
    app.include_router(ws_router)
    app.openapi = _errors_as_json(app.openapi)      # FastAPI's documented way to extend it
    return app


def _errors_as_json(build: Callable[[], dict[str, JSONValue]]) -> Callable[[], dict[str, JSONValue]]:
    """The OpenAPI from `build` (FastAPI's, cached), with every 4xx/5xx answer of a route whose
    success is HTML or CSV described as what it is: JSON (the refusals are JSON everywhere;
    FastAPI files an answer's model under the route's own media type)."""
    def openapi() -> dict[str, JSONValue]:
        schema = build()
        for operations in schema["paths"].values():
            for operation in operations.values():
                for code, answer in operation.get("responses", {}).items():
                    content = answer.get("content", {})
                    if code[0] in "45" and content and "application/json" not in content:
                        answer["content"] = {"application/json": next(iter(content.values()))}
        return schema
    return openapi


def bind_socket(host: str, port: int, send_buffer_bytes: int) -> socket.socket:
    """A listening TCP socket whose accepted connections inherit a fixed SO_SNDBUF.

    A fixed (not auto-tuned) send buffer keeps the backlog a slow websocket reader can build
    small, so when it catches up it gets the newest frame, not seconds-old ones.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, send_buffer_bytes)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(2048)
    sock.setblocking(False)
    return sock


def make_server(app: FastAPI, settings: Settings, *,
                log_level: str = "info") -> tuple[uvicorn.Server, socket.socket]:
    """The uvicorn.Server for `app` (from `create_app`) and its bound listening socket
    (bound now, so a busy port fails here with a clear error and port 0 gets a real one).

    Bounded: at most ICPG_MAX_CONNECTIONS connections (lowered to what the open-file limit
    leaves; see `server.security.capped_protocol`), idle HTTP connections closed after
    ICPG_KEEP_ALIVE_TIMEOUT_S, request target and headers at most MAX_HEADER_BYTES (h11 for an
    incomplete head, `server.security.HeaderGuard` for a complete one), at most as many request tasks as connections; a websocket peer that
    takes no data for ICPG_STREAM_STALL_TIMEOUT_S aborted; repeated log lines about
    floods are rate-limited (`server.security.install_flood_filters`).
    """
    import uvicorn

    cap = connection_cap(settings.max_connections)
    if cap < settings.max_connections:
        log.warning("ICPG_MAX_CONNECTIONS=%d lowered to %d: the open-file limit (ulimit -n) "
                    "leaves no more", settings.max_connections, cap)
    limits = ConnectionLimits(max_connections=cap, idle_timeout_s=settings.keep_alive_timeout_s)
    sock = bind_socket(settings.host, settings.port, settings.send_buffer_bytes)
    install_flood_filters()
    config = uvicorn.Config(app, log_level=log_level, lifespan="on",
                            http=capped_protocol(limits),
                            # a peer that takes no data is aborted after ICPG_STREAM_STALL_TIMEOUT_S
                            # (uvicorn's graceful close never ends for one; it held its slot)
                            ws=stalling_websocket_protocol(settings.stream_stall_timeout_s),
                            ws_ping_interval=20.0,
                            ws_ping_timeout=20.0, timeout_graceful_shutdown=3,
                            timeout_keep_alive=settings.keep_alive_timeout_s,
                            limit_concurrency=cap + 1, h11_max_incomplete_event_size=MAX_HEADER_BYTES,
                            ws_max_size=settings.max_body_bytes,
                            # the stream's frames are sent as they are, not compressed for each
                            # client: permessage-deflate was half the cost of a send (server.stream)
                            ws_per_message_deflate=False)
    return uvicorn.Server(config), sock
