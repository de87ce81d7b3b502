"""What is logged about floods: a message repeated within `interval_s` is dropped and counted,
and the next one that passes says how many were dropped (`RateLimitFilter`); successful polls
of the state and health reads are not access-logged (`QuietReadsFilter`)."""

from __future__ import annotations

import logging
import time

#: loggers that log once per connection or bad request (accept failures, invalid HTTP,
#: concurrency limit, the connection cap's lines in `server.security.uvicorn_protocols`)
FLOOD_LOGGERS = ("asyncio", "uvicorn.error", "icpg.security")
#: reads a client may poll many times a second: their successful GETs are not access-logged
#: (a client polling the state at 100 Hz wrote 100 lines a second, each about 0.2 ms of the
#: API process); a refused or failed one still is
QUIET_READ_PATHS = frozenset({"/api/state", "/api/health"})


class RateLimitFilter(logging.Filter):
    """Lets a message template through at most once per `interval_s`; the next one that passes
    notes how many were dropped in between. Attach to the loggers a flood would fill."""

    def __init__(self, interval_s: float = 10.0) -> None:
        super().__init__()
        self.interval_s = interval_s
        self._last: dict[tuple[str, str], float] = {}
        self._dropped: dict[tuple[str, str], int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg)[:200])
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._dropped[key] = self._dropped.get(key, 0) + 1
            return False
        if len(self._last) > 1000:                      # bounded, whatever the flood logs
            self._last.clear()
            self._dropped.clear()
        self._last[key] = now
        dropped = self._dropped.pop(key, 0)
        if dropped:
            record.msg = f"{record.msg} [{dropped} similar message(s) in the last " \
                         f"{now - last:.0f} s not logged]"
        return True


class QuietReadsFilter(logging.Filter):
    """Drops uvicorn's access line of a successful GET or HEAD of QUIET_READ_PATHS (its args:
    client, method, path with query, HTTP version, status code)."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if not isinstance(args, tuple) or len(args) != 5:
            return True
        _, method, path, _, status = args
        return not (method in ("GET", "HEAD") and isinstance(status, int) and status < 400
                    and str(path).split("?", 1)[0] in QUIET_READ_PATHS)


def install_flood_filters(interval_s: float = 10.0) -> None:
    """Attach one `RateLimitFilter` to each of FLOOD_LOGGERS, and the `QuietReadsFilter` to
    uvicorn's access log (idempotent)."""
    for name in FLOOD_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RateLimitFilter) for f in logger.filters):
            logger.addFilter(RateLimitFilter(interval_s))
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, QuietReadsFilter) for f in access.filters):
        access.addFilter(QuietReadsFilter())
