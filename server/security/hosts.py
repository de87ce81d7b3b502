"""Which host names and page origins this server answers to, and what about the settings exposes
the robot more than it should.

`host_matches` is the one allow-list match (exact names, `*.domain`, `*`): the API's Host check
(`host_allowed`, with `served_hosts`) and the console's (`web.auth`) both use it.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from typing import TYPE_CHECKING

from starlette.types import Scope

from server.security.refusals import header_value

if TYPE_CHECKING:
    from server.config import Settings

#: host names always served (loopback)
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")


def host_matches(hostname: str, patterns: Iterable[str]) -> bool:
    """True when `hostname` (a bare name or address, no port) is one of `patterns`: exact
    names (case-insensitive, a trailing dot ignored), `*.example.org` for its subdomains, `*`
    for any."""
    host = hostname.lower().rstrip(".")
    for pattern in patterns:
        pattern = pattern.strip().lower().rstrip(".")
        if pattern == "*" or pattern == host:
            return True
        if pattern.startswith("*.") and host.endswith(pattern[1:]):
            return True
    return False


def host_allowed(host_header: str | None, allowed: Iterable[str]) -> bool:
    """True when the `Host` header (`name[:port]`, `[v6]:port`) names one of `allowed`
    (see `host_matches`)."""
    if not host_header:
        return False
    host = host_header.strip().lower()
    if host.startswith("["):
        host = host[1:].split("]", 1)[0]
    elif host.count(":") == 1:
        host = host.split(":", 1)[0]
    return host_matches(host, allowed)


def served_hosts(bind_host: str, extra: Iterable[str]) -> list[str]:
    """The host names the API answers to: loopback names, the bound address when it is a
    concrete one (not 0.0.0.0 / ::), and `extra` (ICPG_ALLOWED_HOSTS)."""
    names = list(LOOPBACK_HOSTS)
    if bind_host not in ("0.0.0.0", "::", ""):
        names.append(bind_host)
    names.extend(extra)
    return names


def origin_allowed(origin: str, scope: Scope, listed: Iterable[str]) -> bool:
    """True when `origin` is listed (ICPG_CORS_ORIGINS; `*` lists any) or is this server's own
    origin (scheme and Host of the request: pages served by the API itself, e.g. /docs)."""
    origin = origin.strip().rstrip("/").lower()
    for entry in listed:
        if entry == "*" or entry.strip().rstrip("/").lower() == origin:
            return True
    host = header_value(scope, b"host")
    if not host:
        return False
    scheme = {"ws": "http", "wss": "https"}.get(scope.get("scheme", "http"), scope.get("scheme", "http"))
    return origin == f"{scheme}://{host.strip().lower()}"


def is_loopback(host: str) -> bool:
    """True for loopback addresses and `localhost`."""
    if host.strip().lower().rstrip(".") == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def exposure_warnings(settings: Settings) -> list[str]:
    """What about these settings exposes the robot more than it should (one line each): a
    non-loopback bind without ICPG_TOKEN, `*` in ICPG_ALLOWED_HOSTS or ICPG_CORS_ORIGINS."""
    warnings = []
    if not is_loopback(settings.host) and not settings.token:
        warnings.append(
            f"the API listens on {settings.host} (not loopback) without ICPG_TOKEN: anyone who "
            f"can reach port {settings.port} can command the robot; set ICPG_TOKEN")
    if "*" in settings.allowed_hosts:
        warnings.append("ICPG_ALLOWED_HOSTS contains '*': the Host check (against DNS "
                        "rebinding) is off")
    if "*" in settings.cors_origins:
        warnings.append("ICPG_CORS_ORIGINS contains '*': any web page may call the API and "
                        "open the stream from a visitor's browser")
    return warnings
