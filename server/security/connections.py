"""How many connections the server holds at once, and for how long an idle one stays: the
limits `server.security.uvicorn_protocols` enforces, and the cap the open-file limit allows."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ConnectionLimits:
    """At most `max_connections` at once (HTTP and websocket); an HTTP connection with no
    request in flight for `idle_timeout_s` s is closed."""

    max_connections: int
    idle_timeout_s: float


def connection_cap(max_connections: int, reserve: int = 64) -> int:
    """`max_connections`, lowered to what the open-file limit leaves (minus `reserve` files for
    the database, logs and the console), so accept() never fails for want of descriptors."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    except (ImportError, OSError, ValueError):
        return max_connections
    if soft == resource.RLIM_INFINITY:
        return max_connections
    return max(1, min(max_connections, soft - reserve))
