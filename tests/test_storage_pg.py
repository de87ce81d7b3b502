"""The store on PostgreSQL: the server killed (`pg_ctl stop -m immediate`) in the middle of a
burst of writes, then restarted; an export moved from a station's SQLite file into PostgreSQL."""

from __future__ import annotations

import threading
import time

from sqlalchemy import insert, select

from server.config import Settings
from server.storage import Event, History, StorageError
from server.storage.models import PatientRow, TherapySessionRow
from tests.pg_support import pg_cluster  # noqa: F401 - the session fixture


def test_server_killed_mid_burst_refuses_then_recovers_losing_nothing_acknowledged(pg_cluster):
    url = pg_cluster.create_database("killed_mid_burst")
    history = History.from_settings(Settings(console=False, database_url=url, station="clinic-1",
                                             history_retention_days=0, storage_timeout_s=2))
    acked: dict[int, int] = {}
    refused: list[str] = []
    stop = threading.Event()

    def burst() -> None:
        i = 0
        while not stop.is_set():
            try:
                row = history.record(Event(kind="command", accepted=True, client="burst",
                                           message=f"cmd {i}"))
            except StorageError as exc:
                refused.append(str(exc))
                time.sleep(0.02)
            else:
                acked[i] = row            # acknowledged only once record returned
            i += 1

    writer = threading.Thread(target=burst)
    writer.start()
    try:
        deadline = time.monotonic() + 30
        while len(acked) < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(acked) >= 50
        pg_cluster.stop_immediate()
        while not refused and time.monotonic() < deadline:
            time.sleep(0.01)
        assert refused, "writes while the server is down must raise"
        time.sleep(0.3)
        ok, reason = history.status()
        assert ok is False and "127.0.0.1" in reason and "killed_mid_burst" in reason, reason
        assert "\n" not in refused[0] and "killed_mid_burst" in refused[0]
        down_acks = len(acked)
        pg_cluster.start()
        while history.status()[0] is False and time.monotonic() < deadline + 30:
            time.sleep(0.05)
        assert history.status() == (True, None)
        while len(acked) < down_acks + 50 and time.monotonic() < deadline + 30:
            time.sleep(0.01)
        assert len(acked) >= down_acks + 50, "writes must succeed again after the restart"
    finally:
        stop.set()
        writer.join(30)
    items = history.page(limit=100000)["items"]
    stored = {int(i["message"].split()[1]): i["id"] for i in items}
    missing = sorted(set(acked) - set(stored))
    assert not missing, f"acknowledged but lost: {missing[:10]} of {len(acked)}"
    assert all(stored[i] == row for i, row in acked.items())
    history.close()


def test_a_station_file_moves_into_the_clinic_database(pg_cluster, tmp_path, capsys):
    from server.storage.cli import main

    sqlite_path = tmp_path / "station.sqlite3"
    local = History.from_settings(Settings(console=False, history_path=sqlite_path,
                                           station="robot-3", history_retention_days=0))
    for i in range(30):
        local.record(Event(kind="command", accepted=i % 2 == 0, client="c", message=f"m{i}",
                           request={"i": i, "text": "Ärztin ✓"}, status_code=200 if i % 2 == 0 else 422))
    local.record_refusal(Event(kind="auth", accepted=False, client="x", status_code=401))
    with local._engine.begin() as conn:        # a patient and a session that refers to it
        patient = conn.execute(insert(PatientRow).values(
            station="robot-3", code="P-0042", notes="", limits={}, last_exercise={},
            created=1.0, updated=1.0)).inserted_primary_key[0]
        conn.execute(insert(TherapySessionRow).values(
            patient_id=patient, station="robot-3", state="finished", started=2.0, ended=3.0,
            limits={}, recording="", rows=0, lost=0))
    local.close()
    export = tmp_path / "station.json"
    assert main(["--history", str(sqlite_path), "export", "-o", str(export)]) == 0
    url = pg_cluster.create_database("clinic_import")
    assert main(["--database-url", url, "import", str(export)]) == 0
    assert "events 31" in capsys.readouterr().out
    clinic = History.from_settings(Settings(console=False, database_url=url, station="robot-3",
                                            history_retention_days=0))
    try:
        page = clinic.page(limit=100)
        assert page["total"] == 31
        assert [i["message"] for i in page["items"][1:4]] == ["m29", "m28", "m27"]
        assert page["items"][-1]["request"] == {"i": 0, "text": "Ärztin ✓"}
        assert clinic.page(accepted=False, limit=100)["total"] == 16
        with clinic._engine.connect() as conn:
            joined = conn.execute(select(PatientRow.code, TherapySessionRow.state).join(
                TherapySessionRow, TherapySessionRow.patient_id == PatientRow.id)).all()
        assert [tuple(r) for r in joined] == [("P-0042", "finished")]
    finally:
        clinic.close()


def test_stations_starting_together_upgrade_one_database_once(pg_cluster):
    url = pg_cluster.create_database("together")
    opened: list[History] = []
    errors: list[BaseException] = []

    def start(name: str) -> None:
        try:
            opened.append(History.from_settings(Settings(console=False, database_url=url,
                                                         station=name, history_retention_days=0)))
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=start, args=(f"robot-{k}",)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    try:
        assert not errors, errors
        for history in opened:
            history.record(Event(kind="start", accepted=True, client="server",
                                 message=history.station))
        assert opened[0].page(all_stations=True)["total"] == 4
    finally:
        for history in opened:
            history.close()


def test_the_json_columns_become_postgresqls_json_with_every_stored_value_kept(pg_cluster):
    """Revision 0004 on a database written by 0003 (JSON as TEXT): every JSON column becomes
    `json`, and what the store reads back is what was written, NULL metrics included."""
    from alembic import command
    from sqlalchemy import create_engine, text

    from server.storage import migrate
    from server.storage.therapy import PatientStore, SessionStore

    url = pg_cluster.create_database("json_columns")
    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            command.upgrade(migrate.alembic_config(conn, station="old"), "0003")
            conn.execute(text(
                "INSERT INTO events (ts, station, kind, accepted, status_code, client, message, "
                "request, changed, previous, new) VALUES (1, 'old', 'command', true, 200, 'c', "
                "'m', :request, :changed, :previous, :new)"),
                {"request": '{"text":"Ärztin ✓","n":[1,2.5,null]}', "changed": '["period"]',
                 "previous": '{"period":8.0}', "new": '{"period":6.5}'})
            pid = conn.execute(text(
                "INSERT INTO patients (station, code, notes, limits, last_exercise, created, "
                "updated) VALUES ('old', 'P-1', '', :limits, '{}', 1, 1) RETURNING id"),
                {"limits": '{"lower":[-1.5]}'}).scalar_one()
            conn.execute(text(
                "INSERT INTO therapy_sessions (patient_id, station, state, started, limits, "
                "recording, rows, lost, metrics) VALUES (:pid, 'old', 'running', 2, :limits, "
                "'', 0, 0, NULL)"), {"pid": pid, "limits": '{"lower":[-1.5]}'})
        assert migrate.upgrade(engine, station="new").after == migrate.head_revision()
        with engine.connect() as conn:
            types = dict(conn.execute(text(
                "SELECT table_name || '.' || column_name, data_type FROM information_schema.columns "
                "WHERE column_name IN ('request', 'changed', 'previous', 'new', 'limits', "
                "'last_exercise', 'spec', 'record', 'path', 'metrics', 'summary')")).all())
    finally:
        engine.dispose()
    assert len(types) == 12 and set(types.values()) == {"json"}, types
    history = History.from_settings(Settings(console=False, database_url=url, station="new",
                                             history_retention_days=0))
    try:
        [item] = [i for i in history.page(limit=10, all_stations=True)["items"] if i["station"] == "old"]
        assert item["request"] == {"text": "Ärztin ✓", "n": [1, 2.5, None]}
        assert (item["changed"], item["previous"], item["new"]) == (
            ["period"], {"period": 8.0}, {"period": 6.5})
        patients, sessions = PatientStore(history), SessionStore(history)
        assert patients.get(pid).limits == {"lower": [-1.5]}
        [session] = sessions.list()
        assert session.limits == {"lower": [-1.5]} and session.metrics is None
        sessions.update(session.id, metrics={"repetitions": 5}, summary=None)
        assert sessions.get(session.id).metrics == {"repetitions": 5}
        assert sessions.get(session.id).summary is None
    finally:
        history.close()


def test_0005_adds_the_patients_reach_as_json_and_keeps_every_patient(pg_cluster):
    """Revision 0005 on a database written by 0004: patients.reach is PostgreSQL's `json`, NULL
    for a patient stored before (who keeps their joint ranges); a reach saved after reads back
    as written."""
    from alembic import command
    from sqlalchemy import create_engine, text

    from server.storage import migrate
    from server.storage.therapy import PatientStore

    url = pg_cluster.create_database("patient_reach")
    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            command.upgrade(migrate.alembic_config(conn, station="old"), "0004")
            conn.execute(text(
                "INSERT INTO patients (station, code, notes, limits, last_exercise, created, "
                "updated) VALUES ('old', 'P-1', '', :limits, '{}', 1, 1)"),
                {"limits": '{"lower":[-1.5]}'})
        assert migrate.upgrade(engine, station="new").after == migrate.head_revision() >= "0005"
        with engine.connect() as conn:
            kind = conn.execute(text(
                "SELECT data_type, is_nullable FROM information_schema.columns "
                "WHERE table_name = 'patients' AND column_name = 'reach'")).one()
            stored = conn.execute(text("SELECT reach IS NULL FROM patients")).scalar_one()
    finally:
        engine.dispose()
    assert tuple(kind) == ("json", "YES") and stored is True
    history = History.from_settings(Settings(console=False, database_url=url, station="new",
                                             history_retention_days=0))
    try:
        patients = PatientStore(history)
        [old] = patients.list()
        assert old.reach is None and old.limits == {"lower": [-1.5]}
        reach = {"start_cm": [50, 0, 40], "forward_cm": 15, "back_cm": 5, "left_cm": 10,
                 "right_cm": 10, "up_cm": 12, "down_cm": 5, "top_speed_cm_s": 20}
        pid = patients.create(code="P-2", notes="", limits=old.limits, reach=reach)
        assert patients.get(pid).reach == reach
        assert patients.update(pid, reach=None) and patients.get(pid).reach is None
    finally:
        history.close()


def test_0006_adds_the_sessions_goal_as_text_and_keeps_every_session(pg_cluster):
    """Revision 0006 on a database written by 0005: therapy_sessions.goal is PostgreSQL's
    `text`, NULL for a session stored before (which keeps its other columns); a goal given at
    the start or changed after reads back as written, None clears it."""
    from alembic import command
    from sqlalchemy import create_engine, text

    from server.storage import migrate
    from server.storage.therapy import SessionStore

    url = pg_cluster.create_database("session_goal")
    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            command.upgrade(migrate.alembic_config(conn, station="old"), "0005")
            pid = conn.execute(text(
                "INSERT INTO patients (station, code, notes, limits, last_exercise, created, "
                "updated) VALUES ('old', 'P-1', '', '{}', '{}', 1, 1) RETURNING id")).scalar_one()
            conn.execute(text(
                "INSERT INTO therapy_sessions (patient_id, station, state, started, limits, "
                "recording, rows, lost) VALUES (:pid, 'old', 'reported', 2, :limits, 'r.csv', "
                "250, 0)"), {"pid": pid, "limits": '{"lower":[-1.5]}'})
        assert migrate.upgrade(engine, station="new").after == migrate.head_revision() == "0006"
        with engine.connect() as conn:
            kind = conn.execute(text(
                "SELECT data_type, is_nullable FROM information_schema.columns "
                "WHERE table_name = 'therapy_sessions' AND column_name = 'goal'")).one()
            stored = conn.execute(text("SELECT goal IS NULL FROM therapy_sessions")).scalar_one()
    finally:
        engine.dispose()
    assert tuple(kind) == ("text", "YES") and stored is True
    history = History.from_settings(Settings(console=False, database_url=url, station="new",
                                             history_retention_days=0))
    try:
        sessions = SessionStore(history)
        [old] = sessions.list()
        assert old.goal is None and old.rows == 250 and old.limits == {"lower": [-1.5]}
        goal = "reach 5 cm further forward than last week \u2713"
        sid = sessions.create(pid, limits=old.limits, started=4.0, goal=goal)
        assert sessions.get(sid).goal == goal
        assert sessions.update(old.id, goal="lift the cup") and sessions.get(old.id).goal == "lift the cup"
        assert sessions.update(sid, goal=None) and sessions.get(sid).goal is None
    finally:
        history.close()
