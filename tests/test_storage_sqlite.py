"""The SQLite store: where the default file goes, its pragmas, one server per file, a read-only
file and an unwritable folder, another process's 8 s write lock plus kill -9 of the writer, and
the upgrade of a file written by the pre-Alembic server/history.py."""

from __future__ import annotations

import json
import os
import pwd
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from server.config import Settings
from server.storage import Event, History, StorageError
from server.storage.events import clean_value
from server.storage.migrate import head_revision
from tests.server_support import REPO
from tests.storage_support import child_env, shared_tmpdir, unprivileged_user

LEGACY = REPO / "tests" / "fixtures" / "history-legacy.sqlite3"


def _open(path: Path, **kw) -> History:
    return History.from_settings(Settings(console=False, history_path=path, station="test-station",
                                          history_retention_days=0, **kw))


def test_default_file_is_in_the_user_data_folder_not_the_cwd(tmp_path):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    code = ("from server.config import Settings\nfrom server.storage import History\n"
            "h = History.from_settings(Settings(console=False))\nprint(h.where)\nh.close()\n")
    env = child_env(XDG_DATA_HOME=str(tmp_path / "xdg"), HOME=str(tmp_path / "home"))
    done = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(tmp_path / "xdg" / "icpg" / "history.sqlite3")
    assert (tmp_path / "xdg" / "icpg" / "history.sqlite3").is_file()
    assert list(cwd.iterdir()) == []


def test_wal_foreign_keys_busy_timeout_and_full_sync(tmp_path):
    history = _open(tmp_path / "h.sqlite3", storage_timeout_s=3.5)
    try:
        with history._engine.connect() as conn:
            pragma = {name: conn.exec_driver_sql(f"PRAGMA {name}").scalar()
                      for name in ("journal_mode", "foreign_keys", "busy_timeout", "synchronous")}
    finally:
        history.close()
    assert pragma == {"journal_mode": "wal", "foreign_keys": 1, "busy_timeout": 3500,
                      "synchronous": 2}


_HOLDER = """
import sys
from pathlib import Path
from server.config import Settings
from server.storage import History
h = History.from_settings(Settings(console=False, history_path=Path(sys.argv[1]), station="first"))
print("ready", flush=True)
sys.stdin.readline()
h.close()
"""


def test_a_second_server_on_one_file_is_refused_naming_file_and_pid(tmp_path):
    path = tmp_path / "shared.sqlite3"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path)], cwd=REPO, env=child_env(),
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ready"
        with pytest.raises(StorageError) as err:
            _open(path)
        message = str(err.value)
        assert str(path) in message and f"pid {holder.pid}" in message, message
        assert "\n" not in message
    finally:
        holder.kill()
        holder.wait(10)
    second = _open(path)          # kill -9 released the lock
    second.close()


_AS_USER = """
import json, os, pwd, sys
from pathlib import Path
from server.config import Settings
from server.storage import Event, History, StorageError

scratch, target, user = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
# load every module a store needs while the interpreter's files are still readable
warm = History.from_settings(Settings(console=False, history_path=scratch / "warm.sqlite3"))
warm.record(Event(kind="warm", accepted=True, client="x"))
warm.page()
warm.close()
try:
    History.from_settings(Settings(console=False, history_path=Path("/proc/icpg/none.sqlite3")))
except StorageError:
    pass
if user:
    entry = pwd.getpwnam(user)
    os.setgroups([])
    os.setgid(entry.pw_gid)
    os.setuid(entry.pw_uid)
out = {}
try:
    h = History.from_settings(Settings(console=False, history_path=target, station="s"))
except StorageError as exc:
    out["open_error"] = str(exc)
else:
    out["status"] = list(h.status())
    try:
        out["row"] = h.record(Event(kind="command", accepted=True, client="c"))
    except StorageError as exc:
        out["record_error"] = str(exc)
    out["status_after"] = list(h.status())
    h.close()
print(json.dumps(out))
"""


def _as_unprivileged(scratch: Path, target: Path) -> dict:
    user = unprivileged_user() or ""
    done = subprocess.run([sys.executable, "-c", _AS_USER, str(scratch), str(target), user],
                          cwd=REPO, env=child_env(), capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _give_to_user(path: Path) -> None:
    user = unprivileged_user()
    if user:
        entry = pwd.getpwnam(user)
        os.chown(path, entry.pw_uid, entry.pw_gid)


def test_read_only_file_refuses_writes_naming_the_file():
    root = shared_tmpdir()
    try:
        folder = root / "data"
        folder.mkdir()
        target = folder / "history.sqlite3"
        _open(target).close()
        os.chmod(target, 0o444)
        _give_to_user(folder)                   # the folder is writable, the file is not
        out = _as_unprivileged(root, target)
        assert "open_error" not in out, out
        assert out["status"][0] is False and str(target) in out["status"][1]
        assert str(target) in out["record_error"] and "read-only" in out["record_error"], out
        assert out["status_after"][0] is False
    finally:
        shutil.rmtree(root, ignore_errors=True)


def test_unwritable_folder_is_refused_naming_the_folder():
    root = shared_tmpdir()
    try:
        folder = root / "locked"
        folder.mkdir(mode=0o755)                # root's, not the user's
        out = _as_unprivileged(root, folder / "history.sqlite3")
        assert str(folder) in out["open_error"] and "not writable" in out["open_error"], out
        out = _as_unprivileged(root, folder / "sub" / "history.sqlite3")
        assert str(folder / "sub") in out["open_error"], out
    finally:
        shutil.rmtree(root, ignore_errors=True)


_WRITER = """
import sys, time
from pathlib import Path
from server.config import Settings
from server.storage import Event, History, StorageError
h = History.from_settings(Settings(console=False, history_path=Path(sys.argv[1]), station="w",
                                   history_retention_days=0))
i = 0
while True:
    try:
        row = h.record(Event(kind="command", accepted=True, client="burst", message=f"cmd {i}"))
    except StorageError as exc:
        print(f"refused {i} {exc}", flush=True)
    else:
        print(f"ack {i} {row}", flush=True)     # acknowledged only after record returned
    i += 1
    time.sleep(0.01)
"""

_LOCKER = """
import sqlite3, sys, time
conn = sqlite3.connect(sys.argv[1], isolation_level=None)
conn.execute("BEGIN IMMEDIATE")
print("locked", flush=True)
time.sleep(8.0)
conn.execute("COMMIT")
print("released", flush=True)
"""


@pytest.mark.slow
def test_eight_second_write_lock_and_kill_9_lose_no_acknowledged_row(tmp_path):
    path = tmp_path / "h.sqlite3"
    writer = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], cwd=REPO, env=child_env(),
                              stdout=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(writer.stdout.readline, "")),
                              daemon=True)
    reader.start()

    def acks() -> int:
        return sum(1 for line in list(lines) if line.startswith("ack"))

    try:
        deadline = time.monotonic() + 60
        while acks() < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert acks() >= 20, lines[-5:]
        locker = subprocess.run([sys.executable, "-c", _LOCKER, str(path)], capture_output=True,
                                text=True, timeout=30)
        assert locker.stdout.split() == ["locked", "released"], locker.stderr
        after = acks()
        while acks() < after + 20 and time.monotonic() < deadline + 30:
            time.sleep(0.05)
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait(10)
        reader.join(5)
    acked = {int(p[1]): int(p[2]) for p in (line.split() for line in lines) if p[0] == "ack"}
    refused = [line for line in lines if line.startswith("refused")]
    assert refused, "the 8 s lock should outlast the 5 s busy timeout at least once"
    assert str(path) in refused[0] and "locked" in refused[0]
    history = _open(path)
    try:
        stored = {int(i["message"].split()[1]): i["id"]
                  for i in history.page(limit=100000, all_stations=True)["items"]}
    finally:
        history.close()
    missing = sorted(set(acked) - set(stored))
    assert not missing, f"acknowledged but not stored: {missing[:10]} of {len(acked)}"
    assert all(stored[i] == row for i, row in acked.items())


def _legacy_rows(path: Path) -> list[dict]:
    conn = sqlite3.connect(path)
    conn.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in conn.execute("SELECT * FROM events ORDER BY id")]
    finally:
        conn.close()


def test_file_of_the_pre_alembic_history_upgrades_with_nothing_lost(tmp_path):
    path = tmp_path / "icpg-history.sqlite3"
    shutil.copy(LEGACY, path)
    before = _legacy_rows(path)
    assert len(before) == 26
    history = _open(path)
    try:
        items = history.page(limit=1000)["items"][::-1]
    finally:
        history.close()
    assert len(items) == len(before)
    for old, new in zip(before, items):
        assert new["id"] == old["id"] and new["ts"] == old["ts"] and new["kind"] == old["kind"]
        assert new["accepted"] == bool(old["accepted"]) and new["status_code"] == old["status_code"]
        assert new["client"] == old["client"] and new["message"] == old["message"]
        for key in ("request", "changed", "previous", "new"):
            assert new[key] == clean_value(json.loads(old[key])), key
        assert new["station"] == "test-station" and new["seq"] is None
    assert items[23]["request"] == {"motion": "\ufffd"}         # the lone surrogate pages
    backups = sorted(tmp_path.glob("icpg-history.before-legacy-*.sqlite3"))
    assert len(backups) == 1 and _legacy_rows(backups[0]) == before
    conn = sqlite3.connect(path)
    try:
        assert conn.execute("SELECT version_num FROM alembic_version").fetchall() == [(head_revision(),)]
    finally:
        conn.close()
    again = _open(path)                          # at head: no second backup
    again.close()
    assert len(list(tmp_path.glob("*.before-*"))) == 1


def _icpg(*args: str) -> subprocess.CompletedProcess:
    """`icpg ARGS` as a real subprocess."""
    return subprocess.run([sys.executable, "-m", "icpg.cli", *args], cwd=REPO, env=child_env(),
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def icpg_db(capsys, monkeypatch):
    """`icpg ARGS` through the same dispatcher, in this process (faster than a subprocess)."""
    from icpg.cli import main

    for name in list(os.environ):
        if name.startswith("ICPG_"):
            monkeypatch.delenv(name)

    def run(*args: str) -> subprocess.CompletedProcess:
        capsys.readouterr()
        code = main(list(args))
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out, err)

    return run


def test_icpg_db_upgrade_status_export_backup(tmp_path, icpg_db):
    path = tmp_path / "old.sqlite3"
    shutil.copy(LEGACY, path)
    status = _icpg("db", "--history", str(path), "status")       # the real entry point
    assert status.returncode == 0 and "legacy" in status.stdout and "upgrade" in status.stdout
    run = icpg_db
    up = run("db", "--history", str(path), "--station", "robot-1", "upgrade")
    assert up.returncode == 0, up.stderr
    assert f"upgraded legacy -> {head_revision()}" in up.stdout and "backup" in up.stdout
    status = run("db", "--history", str(path), "status")
    assert "up to date" in status.stdout and "events: 26" in status.stdout
    out = tmp_path / "export.json"
    done = run("db", "--history", str(path), "export", "-o", str(out))
    assert done.returncode == 0, done.stderr
    data = json.loads(out.read_text(encoding="utf-8"))
    assert data["revision"] == head_revision()
    conn = sqlite3.connect(path)
    try:
        every = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                            "AND name NOT LIKE 'sqlite_%'")}
    finally:
        conn.close()
    assert {"alembic_version", "events", "refusal_windows"} <= every
    assert set(data["tables"]) == every                       # every table of the database
    assert len(data["tables"]["events"]) == 26
    assert {r["station"] for r in data["tables"]["events"]} == {"robot-1"}
    done = run("db", "--history", str(path), "export", "-f", "csv", "-o", str(tmp_path / "csv"))
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "csv").iterdir()) == sorted(f"{t}.csv" for t in every)
    assert len((tmp_path / "csv" / "events.csv").read_text(encoding="utf-8").splitlines()) >= 27
    done = run("db", "--history", str(path), "backup", str(tmp_path / "copy.sqlite3"))
    assert done.returncode == 0 and len(_legacy_rows(tmp_path / "copy.sqlite3")) == 26
    missing = run("db", "--history", str(tmp_path / "none.sqlite3"), "status")
    assert missing.returncode == 1 and str(tmp_path / "none.sqlite3") in missing.stderr


def test_icpg_db_upgrade_refuses_beside_a_running_server(tmp_path, icpg_db):
    run = icpg_db
    path = tmp_path / "busy.sqlite3"
    history = _open(path)
    try:
        done = run("db", "--history", str(path), "upgrade")
        assert done.returncode == 1 and str(path) in done.stderr and "pid" in done.stderr
        status = run("db", "--history", str(path), "status")      # reading is fine
        assert status.returncode == 0, status.stderr
    finally:
        history.close()


def test_a_database_from_a_newer_icpg_is_refused_naming_it(tmp_path):
    path = tmp_path / "h.sqlite3"
    _open(path).close()
    conn = sqlite3.connect(path)
    conn.execute("UPDATE alembic_version SET version_num = '9999'")
    conn.commit()
    conn.close()
    with pytest.raises(StorageError) as err:
        _open(path)
    assert str(path) in str(err.value) and "'9999'" in str(err.value) and "newer" in str(err.value)


def test_json_columns_keep_their_text_and_a_hand_edited_cell_still_pages(tmp_path):
    """On SQLite a JSON column is TEXT holding the JSON as written (a JSON number stays the text
    `5`, not an INTEGER, so it reads back as written); a cell edited into something that is not
    JSON pages as {"unreadable": ...} instead of breaking the page."""
    path = tmp_path / "h.sqlite3"
    history = History.from_settings(Settings(console=False, history_path=path,
                                             history_retention_days=0))
    try:
        first = history.record(Event(kind="command", accepted=True, client="c", message="m",
                                     request=5, status_code=200))
        second = history.record(Event(kind="command", accepted=True, client="c", message="m",
                                      request={"period": 6.5}, status_code=200))
    finally:
        history.close()
    conn = sqlite3.connect(path)
    try:
        assert conn.execute("SELECT typeof(request), request FROM events WHERE id = ?",
                            (first,)).fetchone() == ("text", "5")
        conn.execute("UPDATE events SET new = '{not json' WHERE id = ?", (second,))
        conn.commit()
    finally:
        conn.close()
    history = History.from_settings(Settings(console=False, history_path=path,
                                             history_retention_days=0))
    try:
        items = {i["id"]: i for i in history.page(limit=10)["items"]}
        assert items[first]["request"] == 5
        assert items[second]["request"] == {"period": 6.5}
        assert items[second]["new"] == {"unreadable": "{not json"}
    finally:
        history.close()


REACH = {"start_cm": [50, 0, 40], "forward_cm": 15, "back_cm": 5, "left_cm": 10, "right_cm": 10,
         "up_cm": 12, "down_cm": 5, "top_speed_cm_s": 20}


def test_0005_adds_the_patients_reach_keeping_every_patient_and_downgrades(tmp_path):
    """Revision 0005 on a file written by 0004: patients.reach is added (TEXT, NULL for every
    patient stored before, who keeps their joint ranges); a reach saved after reads back as
    written; downgrading to 0004 drops the column and keeps the patients."""
    from alembic import command
    from sqlalchemy import create_engine, text

    from server.storage import migrate
    from server.storage.therapy import PatientStore

    path = tmp_path / "h.sqlite3"
    engine = create_engine(f"sqlite:///{path}")
    try:
        with engine.begin() as conn:
            command.upgrade(migrate.alembic_config(conn, station="old"), "0004")
            conn.execute(text(
                "INSERT INTO patients (station, code, notes, limits, last_exercise, created, "
                "updated) VALUES ('old', 'P-1', 'n', :limits, '{}', 1, 1)"),
                {"limits": '{"lower":[-1.5],"upper":[1.5],"max_velocity":[0.5]}'})
        assert migrate.upgrade(engine, station="new").after == migrate.head_revision() >= "0005"
    finally:
        engine.dispose()
    conn = sqlite3.connect(path)
    try:
        columns = {r[1]: r[2] for r in conn.execute("PRAGMA table_info(patients)")}
        assert columns["reach"] == "TEXT"
        assert conn.execute("SELECT reach FROM patients").fetchall() == [(None,)]
    finally:
        conn.close()
    history = _open(path)
    try:
        patients = PatientStore(history)
        [old] = patients.list()
        assert old.reach is None and old.limits["lower"] == [-1.5] and old.notes == "n"
        pid = patients.create(code="P-2", notes="", limits=old.limits, reach=REACH)
        assert patients.get(pid).reach == REACH
        assert patients.update(pid, reach=None) and patients.get(pid).reach is None
        assert patients.update(pid, reach=REACH) and patients.get(pid).reach == REACH
    finally:
        history.close()
    engine = create_engine(f"sqlite:///{path}")
    try:
        with engine.begin() as conn:
            command.downgrade(migrate.alembic_config(conn, station="new"), "0004")
            assert "reach" not in {r[1] for r in conn.execute(text("PRAGMA table_info(patients)"))}
            assert conn.execute(text("SELECT count(*) FROM patients")).scalar_one() == 2
    finally:
        engine.dispose()


def test_0006_adds_the_sessions_goal_keeping_every_session_and_downgrades(tmp_path):
    """Revision 0006 on a file written by 0005: therapy_sessions.goal is added (TEXT, NULL for
    every session stored before, which keeps its other columns); a goal given at the start or
    changed after reads back as written, None clears it; downgrading to 0005 drops the column
    and keeps the sessions."""
    from alembic import command
    from sqlalchemy import create_engine, text

    from server.storage import migrate
    from server.storage.therapy import SessionStore

    path = tmp_path / "h.sqlite3"
    engine = create_engine(f"sqlite:///{path}")
    try:
        with engine.begin() as conn:
            command.upgrade(migrate.alembic_config(conn, station="old"), "0005")
            conn.execute(text(
                "INSERT INTO patients (station, code, notes, limits, last_exercise, created, "
                "updated) VALUES ('old', 'P-1', '', '{}', '{}', 1, 1)"))
            conn.execute(text(
                "INSERT INTO therapy_sessions (patient_id, station, state, started, ended, limits, "
                "recording, rows, lost, summary) VALUES (1, 'old', 'reported', 2, 3, :limits, "
                "'session-1/recording.csv', 250, 1, :summary)"),
                {"limits": '{"lower":[-1.5]}', "summary": '{"repetitions":5}'})
        assert migrate.upgrade(engine, station="new").after == migrate.head_revision() == "0006"
    finally:
        engine.dispose()
    conn = sqlite3.connect(path)
    try:
        columns = {r[1]: (r[2], r[3]) for r in conn.execute("PRAGMA table_info(therapy_sessions)")}
        assert columns["goal"] == ("TEXT", 0)                  # nullable
        assert conn.execute("SELECT goal FROM therapy_sessions").fetchall() == [(None,)]
    finally:
        conn.close()
    history = _open(path)
    try:
        sessions = SessionStore(history)
        [old] = sessions.list()
        assert old.goal is None and old.state == "reported" and old.rows == 250
        assert old.summary == {"repetitions": 5} and old.recording == "session-1/recording.csv"
        goal = "reach 5 cm further forward than last week \u2713"
        sid = sessions.create(1, limits=old.limits, started=4.0, goal=goal)
        assert sessions.get(sid).goal == goal
        assert sessions.update(old.id, goal="lift the cup") and sessions.get(old.id).goal == "lift the cup"
        assert sessions.update(sid, goal=None) and sessions.get(sid).goal is None
        assert not sessions.update(999, goal="x")               # no such session
    finally:
        history.close()
    engine = create_engine(f"sqlite:///{path}")
    try:
        with engine.begin() as conn:
            command.downgrade(migrate.alembic_config(conn, station="new"), "0005")
            assert "goal" not in {r[1] for r in conn.execute(text(
                "PRAGMA table_info(therapy_sessions)"))}
            assert conn.execute(text("SELECT count(*) FROM therapy_sessions")).scalar_one() == 2
            assert conn.execute(text("SELECT rows FROM therapy_sessions WHERE id = 1")).scalar_one() == 250
    finally:
        engine.dispose()
