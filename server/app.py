"""The FastAPI application around a `Controller` (which the caller starts and stops)."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse

from server.controller import CommandError, Controller, _jsonable
from server.routes import commands, status
from server.routes.deps import client_id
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
            first = errors[0] if errors else {}
            where = ".".join(str(p) for p in first.get("loc", []))
            controller.refuse(
                _KIND_OF_PATH.get(request.url.path, "request"), client=client_id(request),
                status_code=422, message=f"{where}: {first.get('msg', 'invalid request')}",
                request={"errors": errors[:5]})
        return JSONResponse({"detail": errors}, status_code=422)

    app.include_router(status.router)
    app.include_router(commands.router)
    app.include_router(commands.read_router)
    app.include_router(ws_router)
    return app
