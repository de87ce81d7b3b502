"""FastAPI dependencies: the controller, the caller's identity, and the bearer-token check.

The dependencies are `async def`: FastAPI runs a plain `def` dependency in its thread pool, one
hand-off per dependency per request (about 0.1-0.3 ms each on a busy machine), and these only
read the request. The one that can block (recording a refused token) hands that to the pool.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from server.controller import CommandError, Controller


#: the history's `kind` of a refusal on each state-changing path
KIND_OF_PATH = {"/api/command": "command", "/api/mode": "mode", "/api/program": "program",
                "/api/hold": "hold", "/api/resume": "resume"}


def kind_of_path(path: str) -> str:
    """The history `kind` a refused call to `path` is recorded under ("request" for others)."""
    return KIND_OF_PATH.get(path, "request")


async def get_controller(request: Request) -> Controller:
    return request.app.state.controller


def client_id(request: Request) -> str:
    """`http <host>:<port>`, plus the caller's self-chosen name from `X-ICPG-Client`."""
    peer = request.client
    where = f"{peer.host}:{peer.port}" if peer else "unknown"
    name = request.headers.get("x-icpg-client", "")[:80]
    name = "".join(ch for ch in name if ch.isprintable())
    return f"http {where}" + (f" ({name})" if name else "")


async def client_of_request(request: Request) -> str:
    """`client_id` as a dependency."""
    return client_id(request)


ControllerDep = Annotated[Controller, Depends(get_controller)]
ClientDep = Annotated[str, Depends(client_of_request)]


def has_token(request: Request, token: str) -> bool:
    """True when the request carries `Authorization: Bearer <token>` (compared in constant time,
    as bytes: the header's raw bytes against the token's UTF-8, so a non-ASCII token works)."""
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    try:
        expected = token.encode("utf-8", "surrogateescape")
    except UnicodeEncodeError:
        return False
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode("latin-1"), expected)


def require_token(request: Request, controller: ControllerDep, client: ClientDep) -> None:
    """When ICPG_TOKEN is set, refuse (401) a call without the right
    `Authorization: Bearer <token>` (every state-changing call, and the reads that show who
    called and what they sent: the history and the recording); the refusal is recorded."""
    token = controller.settings.token
    if not token or has_token(request, token):
        return
    header = request.headers.get("authorization", "")
    message = ("missing bearer token: send `Authorization: Bearer <token>`" if not header
               else "wrong bearer token")
    controller.refuse("auth", client=client, status_code=401, message=message,
                      request={"method": request.method, "path": request.url.path})
    raise CommandError(401, message, {})


#: declares the bearer scheme in the OpenAPI (so /docs has an "Authorize" button and clients
#: see which routes need the token); the check itself is `require_token`'s, as before
bearer_scheme = HTTPBearer(
    auto_error=False, scheme_name="token",
    description="ICPG_TOKEN, when the service has one: `Authorization: Bearer <token>`")


async def require_token_of_route(request: Request, controller: ControllerDep, client: ClientDep,
                                 _credentials: Annotated[HTTPAuthorizationCredentials | None,
                                                         Security(bearer_scheme)]) -> None:
    """`require_token` as a route dependency that also declares the bearer scheme (a refusal,
    which writes to the history, in the thread pool)."""
    token = controller.settings.token
    if not token or has_token(request, token):
        return
    await run_in_threadpool(require_token, request, controller, client)


AuthDep = Depends(require_token_of_route)
