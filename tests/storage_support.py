"""Helpers for the storage tests: a store on either backend (SQLite file or a fresh database in
the throwaway PostgreSQL cluster of tests.pg_support), and child processes that use a store."""

from __future__ import annotations

import os
import pwd
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.config import Settings
from server.storage import History
from tests.pg_support import PostgresCluster
from tests.server_support import REPO


@dataclass
class Backend:
    """Where a test's store lives: `kind` "sqlite" or "postgresql", the settings naming it."""

    kind: str
    settings: dict[str, Any]
    cluster: PostgresCluster | None = None
    opened: list[History] = field(default_factory=list)

    def open(self, **overrides: Any) -> History:
        """History.from_settings for this backend (retention off unless overridden)."""
        values = {"console": False, "station": "test-station", "history_retention_days": 0,
                  **self.settings, **overrides}
        history = History.from_settings(Settings(**values))
        self.opened.append(history)
        return history

    def close_all(self) -> None:
        for history in self.opened:
            history.close()


def make_backend(kind: str, tmp_path: Path, cluster: PostgresCluster | None) -> Backend:
    if kind == "sqlite":
        return Backend("sqlite", {"history_path": tmp_path / "history.sqlite3"})
    assert cluster is not None
    url = cluster.create_database(f"t_{uuid.uuid4().hex[:12]}")
    return Backend("postgresql", {"database_url": url}, cluster)


def child_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ICPG_")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def unprivileged_user() -> str | None:
    """A user without root's power over file modes when running as root (None otherwise: the
    current user is already subject to them)."""
    if os.geteuid() != 0:
        return None
    for name in ("nobody", "postgres"):
        try:
            pwd.getpwnam(name)
            return name
        except KeyError:
            continue
    raise RuntimeError("running as root and no unprivileged user (nobody) to test file modes with")


def shared_tmpdir() -> Path:
    """A temp folder the unprivileged user can enter (pytest's tmp_path is private to root)."""
    path = Path(tempfile.mkdtemp(prefix="icpg-store-"))
    os.chmod(path, 0o755)
    return path
