"""The icpg data layer: the session history (accepted commands and refusals), on SQLAlchemy 2
with Alembic migrations; SQLite by default, PostgreSQL for a clinic with several stations.

    from server.storage import History, Event, StorageError
    history = History.from_settings(settings)   # open, upgrade, lock (SQLite)
    row_id = history.record(Event(kind="command", accepted=True, client="tablet"))  # durable
    history.page(limit=50)                      # {"total", "offset", "limit", "items"}

Modules: `events` (the record type, cleaning and size limits), `models` (tables), `store`
(History), `database` (which database, engines, `StorageError`), `marks` (best-effort updates),
`retention`, `probe` (health), `migrate` (Alembic upgrades, SQLite backups), `lock` (one server
per SQLite file), `export` (CSV/JSON of every table), `therapy` (patients, exercises, sessions),
`cli` (`icpg db ...`).
"""

from server.storage.database import StorageError, StoreOptions, default_sqlite_path
from server.storage.events import Event
from server.storage.store import History

__all__ = ["Event", "History", "StorageError", "StoreOptions", "default_sqlite_path"]
