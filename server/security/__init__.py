"""The API's outer defences: what a request must look like before any route sees it, how many
connections the server holds, what is echoed back, and what is logged about floods. One module
a job:

- `guards`: `HeaderGuard`, `HostGuard`, `OriginGuard` (the request's head), and `body`:
  `BodyGuard` (its body): ASGI middlewares, in the order `server.app.create_app` wires them;
- `refusals`: how they answer a refusal and record it in the history (`RefusalRecorder`);
- `hosts`: the Host and Origin allow-lists (`host_matches`, shared with the console) and
  `exposure_warnings`;
- `echo`: bounded, JSON-safe copies of what is echoed back or stored (`safe_text`,
  `safe_jsonable`, `SafeJSONResponse`);
- `connections` and `uvicorn_protocols`: the connection cap, the idle timeout and the aborted
  stalled websocket, in the uvicorn protocols;
- `floods`: the log's rate limit (`RateLimitFilter`).

The names other packages use are re-exported here.
"""

from server.security.body import BodyGuard
from server.security.connections import ConnectionLimits, connection_cap
from server.security.echo import ECHO_CHARS, JSONValue, SafeJSONResponse, safe_jsonable, safe_text
from server.security.floods import RateLimitFilter, install_flood_filters
from server.security.guards import MAX_HEADER_BYTES, HeaderGuard, HostGuard, OriginGuard
from server.security.hosts import exposure_warnings, host_matches, served_hosts
from server.security.refusals import STATE_CHANGING, RefusalRecorder
from server.security.uvicorn_protocols import capped_protocol, stalling_websocket_protocol

__all__ = [
    "ECHO_CHARS", "MAX_HEADER_BYTES", "STATE_CHANGING", "BodyGuard", "ConnectionLimits",
    "HeaderGuard", "HostGuard", "JSONValue", "OriginGuard", "RateLimitFilter", "RefusalRecorder",
    "SafeJSONResponse", "capped_protocol", "connection_cap", "exposure_warnings", "host_matches",
    "install_flood_filters", "safe_jsonable", "safe_text", "served_hosts",
    "stalling_websocket_protocol",
]
