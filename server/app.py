"""The FastAPI application around a `Controller` (which the caller starts and stops)."""

from __future__ import annotations

import socket
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.controller import CommandError, Controller, _jsonable
from server.routes import commands, status
from server.routes.deps import client_id, require_token
from server.ws import FrameEncoder
from server.ws import router as ws_router

_STATE_CHANGING = {"POST", "PUT", "DELETE", "PATCH"}
_KIND_OF_PATH = {"/api/command": "command", "/api/mode": "mode", "/api/program": "program",
                 "/api/hold": "hold", "/api/resume": "resume"}


def _clean_errors(errors: list[Any]) -> list[dict[str, Any]]:
    """Pydantic errors made JSON-safe (a NaN input would otherwise fail to serialise)."""
    out = []
    for err in errors:
        item = {"type": err.get("type"), "loc": list(err.get("loc", ())), "msg": err.get("msg")}
        if "input" in err:
            item["input"] = _jsonable(err["input"])
        out.append(item)
    return out


def create_app(controller: Controller) -> FastAPI:
    """Build the app. Routes: see `server.routes`; websocket: `server.ws`."""
    app = FastAPI(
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
    app.state.frame_encoder = FrameEncoder()
    app.state.stream_clients = set()

    origins = controller.settings.cors_origins
    if origins:
        app.add_middleware(CORSMiddleware, allow_origins=origins, allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type", "X-ICPG-Client"])

    @app.exception_handler(CommandError)
    async def _command_error(request: Request, exc: CommandError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status_code == 401 else None
        body = {"detail": exc.message, **_jsonable({k: v for k, v in exc.detail.items() if k != "detail"})}
        return JSONResponse(body, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = _clean_errors(exc.errors())
        if request.method in _STATE_CHANGING:
            # the body is parsed before the route's dependencies run: check the token first,
            # so a caller without it learns nothing about the body
            try:
                require_token(request, controller, client_id(request))
            except CommandError as auth_error:
                return await _command_error(request, auth_error)
            first = errors[0] if errors else {}
            where = ".".join(str(p) for p in first.get("loc", []))
            controller.refuse(
                _KIND_OF_PATH.get(request.url.path, "request"), client=client_id(request),
                status_code=422, message=f"{where}: {first.get('msg', 'invalid request')}",
                request={"errors": errors[:5]})
        return JSONResponse({"detail": errors}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code != 400:
            return JSONResponse({"detail": exc.detail}, status_code=exc.status_code,
                                headers=getattr(exc, "headers", None))
        # FastAPI answers 400 for a body it cannot decode (not UTF-8): that is malformed input
        # like any other, so it is a 422 and a recorded refusal
        errors = [{"type": "body_decode", "loc": ["body"], "msg": str(exc.detail)}]
        return await _validation_error(request, RequestValidationError(errors))

    app.include_router(status.router)
    app.include_router(commands.router)
    app.include_router(commands.read_router)
    app.include_router(ws_router)
    return app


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


def make_server(controller: Controller, *, log_level: str = "info") -> tuple[Any, socket.socket]:
    """The uvicorn.Server for `create_app(controller)` and its bound listening socket
    (bound now, so a busy port fails here with a clear error and port 0 gets a real one)."""
    import uvicorn

    settings = controller.settings
    sock = bind_socket(settings.host, settings.port, settings.send_buffer_bytes)
    config = uvicorn.Config(create_app(controller), log_level=log_level, lifespan="on",
                            ws_ping_interval=20.0, ws_ping_timeout=20.0,
                            timeout_graceful_shutdown=3)
    return uvicorn.Server(config), sock
