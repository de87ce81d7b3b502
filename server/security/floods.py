"""What is logged about floods: a message repeated within `interval_s` is dropped and counted,
and the next one that passes says how many were dropped (`RateLimitFilter`)."""

from __future__ import annotations

import logging
import time

#: loggers that log once per connection or bad request (accept failures, invalid HTTP,
#: concurrency limit, the connection cap's lines in `server.security.uvicorn_protocols`)
FLOOD_LOGGERS = ("asyncio", "uvicorn.error", "icpg.security")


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


def install_flood_filters(interval_s: float = 10.0) -> None:
    """Attach one `RateLimitFilter` to each of FLOOD_LOGGERS (idempotent)."""
    for name in FLOOD_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RateLimitFilter) for f in logger.filters):
            logger.addFilter(RateLimitFilter(interval_s))
