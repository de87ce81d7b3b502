"""State-changing calls. Each needs the bearer token when ICPG_TOKEN is set."""

from __future__ import annotations

from fastapi import APIRouter

from server.records import JSONObject
from server.routes import schemas
from server.routes.deps import AuthDep, ClientDep, ControllerDep

_ERRORS = {401: {"model": schemas.Error, "description": "missing or wrong bearer token"},
           409: {"model": schemas.Error, "description": "conflicts with the current state"},
           422: {"model": schemas.Error, "description": "invalid value (names the key and what is allowed)"},
           429: {"model": schemas.Error, "description": "busy: too many commands in flight; try again in a moment"}}

router = APIRouter(prefix="/api", tags=["commands"], dependencies=[AuthDep], responses=_ERRORS)


@router.post("/command", response_model=schemas.CommandResult)
def command(body: schemas.CommandRequest, controller: ControllerDep,
            client: ClientDep) -> schemas.CommandResult:
    """Switch motion and/or period (y, dy stay continuous). Unknown motion: 422 listing the
    valid names; period at or below T_min: 422 stating T_min. Ends a hold, cancels a program."""
    return controller.command(body.motion, body.period, client=client)


@router.put("/mode", response_model=schemas.CommandResult)
def mode(body: schemas.ModeRequest, controller: ControllerDep,
         client: ClientDep) -> schemas.CommandResult:
    """Set gamma online: 0 = AS, > 0 = AOS (at most ICPG_MAX_GAMMA)."""
    return controller.set_mode(body.gamma, client=client)


@router.post("/hold", response_model=schemas.CommandResult)
def hold(controller: ControllerDep, client: ClientDep) -> schemas.CommandResult:
    """Smoothly hold the current posture (a constant target at the current output)."""
    return controller.hold(client=client)


@router.post("/resume", response_model=schemas.CommandResult)
def resume(controller: ControllerDep, client: ClientDep) -> schemas.CommandResult:
    """Return from a hold to the motion and period held from (409 when not holding)."""
    return controller.resume(client=client)


@router.post("/program", response_model=schemas.ProgramResult)
def start_program(body: schemas.ProgramRequest, controller: ControllerDep,
                  client: ClientDep) -> JSONObject:
    """Run a timeline from now: entries [{t (s from now), motion?, period?}], t non-decreasing.
    Every entry is checked (motion names, T_min) before anything runs."""
    entries = [e.model_dump(exclude_none=True) for e in body.entries]
    return controller.start_program(entries, client=client)


@router.delete("/program", response_model=schemas.ProgramResult)
def cancel_program(controller: ControllerDep, client: ClientDep) -> JSONObject:
    """Cancel the running program (409 when none runs); the current motion keeps playing."""
    return controller.cancel_program(client=client)


# GET /api/program is read-only: registered on its own router without the token dependency
read_router = APIRouter(prefix="/api", tags=["commands"])


@read_router.get("/program", response_model=schemas.ProgramStatus)
def program_status(controller: ControllerDep) -> schemas.ProgramStatus:
    """Progress of the current (or last) program."""
    return controller.program_status()
