"""Retention: delete one station's oldest rows (ICPG_HISTORY_RETENTION_DAYS, default 365;
ICPG_HISTORY_RETENTION_ROWS, default 0 = no row limit), in batches. Other stations' rows in a
shared database are theirs to prune. `History` runs it at start and then hourly, from its
background thread.
"""

from __future__ import annotations

import logging
import threading
import time

from sqlalchemy import Connection, Engine, delete, select
from sqlalchemy.exc import SQLAlchemyError

from server.storage.database import StoreOptions, short_error
from server.storage.models import EventRow, RefusalWindow

log = logging.getLogger(__name__)

#: seconds between two runs of retention by the store's background thread
RETENTION_INTERVAL_S = 3600.0
#: events deleted per transaction
RETENTION_BATCH = 5000


def prune(engine: Engine, opts: StoreOptions, closed: threading.Event) -> int:
    """Apply retention to station `opts.station`'s rows now (stopping between batches once
    `closed` is set); returns how many events were deleted. Never raises for the database."""
    station = opts.station
    deleted = 0
    try:
        with engine.begin() as conn:
            if opts.retention_days > 0:
                cutoff = time.time() - opts.retention_days * 86400.0
                conn.execute(delete(RefusalWindow).where(RefusalWindow.station == station,
                                                         RefusalWindow.window_start < cutoff))
        while not closed.is_set():
            with engine.begin() as conn:
                ids = _prune_ids(conn, opts)
                if not ids:
                    break
                conn.execute(delete(EventRow).where(EventRow.id.in_(ids)))
                deleted += len(ids)
    except (SQLAlchemyError, OSError) as exc:
        log.warning("history: retention not applied: %s", short_error(exc))
    if deleted:
        log.info("history: retention deleted %d event(s) of station %s", deleted, station)
    return deleted


def _prune_ids(conn: Connection, opts: StoreOptions) -> list[int]:
    mine = EventRow.station == opts.station
    ids: list[int] = []
    if opts.retention_days > 0:
        cutoff = time.time() - opts.retention_days * 86400.0
        ids = list(conn.execute(select(EventRow.id).where(mine, EventRow.ts < cutoff)
                                .order_by(EventRow.id).limit(RETENTION_BATCH)).scalars())
    if not ids and opts.retention_rows > 0:
        # the id of the oldest row to keep; everything of this station below it goes
        keep_from = conn.execute(select(EventRow.id).where(mine).order_by(EventRow.id.desc())
                                 .offset(opts.retention_rows - 1).limit(1)).scalar()
        if keep_from is not None:
            ids = list(conn.execute(select(EventRow.id).where(mine, EventRow.id < keep_from)
                                    .order_by(EventRow.id).limit(RETENTION_BATCH)).scalars())
    return ids
