"""Read-only views: health, robot, motions, state, recording, history."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse

from server.records import JSONObject
from server.routes import schemas
from server.routes.deps import AuthDep, ControllerDep
from server.security import exposure_warnings
from server.storage import events

router = APIRouter(prefix="/api", tags=["status"])

#: the reads that show who called and what they sent need the token when one is set
_UNAUTHORIZED = {401: {"model": schemas.Error, "description": "missing or wrong bearer token"}}


@router.get("/health", response_model=schemas.Health)
def health(controller: ControllerDep, request: Request) -> JSONObject:
    """`ok`, or `degraded` with the reasons (loop fault in the last ICPG_FAULT_HOLD_S s, loop
    thread not running, history write errors); also the number of stream clients, and
    `warnings`: settings that expose the robot (a non-loopback bind without ICPG_TOKEN, ...)."""
    return controller.health() | {"stream_clients": len(request.app.state.stream_clients),
                                  "warnings": exposure_warnings(controller.settings)}


@router.get("/robot", response_model=schemas.Robot)
def robot(controller: ControllerDep) -> JSONObject:
    """Joint names, limits (rad, rad/s), gains, loop rate."""
    return controller.robot_info()


@router.get("/motions", response_model=list[schemas.MotionInfo])
def motions(controller: ControllerDep) -> list[schemas.MotionInfo]:
    """The motion library: name, kind, nominal period (s), T_min (s, computed by the server from
    the robot's velocity limit), description."""
    return controller.motion_list()


@router.get("/state", response_model=schemas.State)
async def state(controller: ControllerDep) -> schemas.State:
    """The newest loop sample plus mode, Lyapunov value, `converged`, program and loop timing."""
    # on the event loop: a read of shared memory (tens of us), no lock, no database
    return controller.state()


# CSV text, not JSON: no response model; `responses` names the media type
@router.get("/recording.csv", response_class=StreamingResponse, response_model=None,
            dependencies=[AuthDep],
            responses={200: {"content": {"text/csv": {}}}, **_UNAUTHORIZED})
def recording(controller: ControllerDep,
              seconds: Annotated[float | None, Query(gt=0, le=3600, allow_inf_nan=False,
                                                     description="only the last this many s")] = None
              ) -> StreamingResponse:
    """The last ICPG_RECORD_SECONDS s of reference (q, dq, ddq, ee) and measured (mq, mdq)
    trajectory at ICPG_RECORD_RATE Hz, one row per sample (t in CPG time, s), read from the
    ring and sent a block of rows at a time. Needs the token when one is set."""
    text = controller.recording.iter_csv(seconds)
    return StreamingResponse((piece.encode() for piece in text), media_type="text/csv",
                             headers={"Content-Disposition": 'attachment; filename="recording.csv"'})


@router.get("/history", response_model=schemas.HistoryPage, dependencies=[AuthDep],
            responses=_UNAUTHORIZED)
def history(controller: ControllerDep,
            limit: Annotated[int, Query(ge=1, le=1000)] = 50,
            offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
            kind: Annotated[str | None, Query(max_length=40)] = None,
            accepted: Annotated[Literal["true", "false"] | None,
                                Query()] = None) -> events.HistoryPage:
    """The session record, newest first: every accepted command and every refusal (with the
    callers' addresses and what they sent: needs the token when one is set)."""
    flag = None if accepted is None else accepted == "true"
    return controller.history_page(limit=limit, offset=offset, kind=kind, accepted=flag)
