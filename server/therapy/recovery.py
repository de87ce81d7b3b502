"""A running session's recovery point: what a restart of the whole service needs to continue it.

While a session runs, `Checkpointer` writes `therapy/session-<id>/checkpoint.json` every
`CHECKPOINT_S` s (atomically: a temporary file, fsync, rename). It holds the posture, the
sequence number and CPG time of the newest frame, the patient's limits and exercises, what
Resume plays and the program with its progress. Ending the session deletes it; so a file that is
there when `icpg serve` starts names a session a crash interrupted. The controller then starts
its runtime from it (`Controller.launch`): `still` at that posture, inside the patient's limits,
with the program paused where it was, sequence numbers and CPG time carrying on (advanced by the
wall time the service was down, so neither goes back). The therapy service takes the session up
again, and Resume by the operator continues it.

The file lives beside the session's recording, on the station's own disk, so a database outage
does not stop it being written.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:
    from server.config import Settings

log = logging.getLogger(__name__)

#: seconds between two recovery points of a running session
CHECKPOINT_S = 0.5
FILE_NAME = "checkpoint.json"


class SavedMotion(BaseModel):
    """A motion added while the service ran (a patient's exercise), as plain data: offset (n,),
    cos and sin (n, m) rad, nominal period s."""

    model_config = ConfigDict(allow_inf_nan=False)
    name: str
    offset: list[float]
    cos: list[list[float]]
    sin: list[list[float]]
    period: float
    description: str = ""
    owner: int | None = None


class SavedEntry(BaseModel):
    """A program entry by motion name ("rest" for a rest): see `server.runtime.commands`."""

    t: float
    motion: str
    period: float | None
    after_cycles: float | None = None
    after_s: float | None = None
    set_index: int | None = None


class SavedProgram(BaseModel):
    """A program and its progress: next entry, program time elapsed (s), program time the
    current entry was applied at (s), cycles the current entry has played."""

    entries: list[SavedEntry]
    next_index: int
    elapsed: float
    mark_elapsed: float
    cycles: float
    client: str | None = None
    program_id: int = 0


class RecoveryPoint(BaseModel):
    """Everything a restart needs to continue session `session` of patient `patient`.

    wall: unix time of the point, s. seq, t (s), phase (s): the newest frame's. q: its posture,
    rad. gamma: the phase gain. limits: the patient's {lower, upper, max_velocity}, rad and rad/s.
    resume: what Resume plays (motion name, "rest", or None) and its period (s).
    """

    model_config = ConfigDict(allow_inf_nan=False)
    session: int
    patient: int
    wall: float
    seq: int
    t: float
    phase: float
    q: list[float]
    gamma: float
    limits: dict[str, list[float]]
    motions: list[SavedMotion] = Field(default_factory=list)
    resume_motion: str | None = None
    resume_period: float | None = None
    program: SavedProgram | None = None


def data_folder_for(settings: "Settings") -> Path:
    """The therapy data folder: `therapy/` beside the SQLite history file, or in the user's data
    folder (platformdirs) when the history is a database server."""
    from server.storage.store import database_target

    _url, path = database_target(settings)
    if path is not None:
        return Path(os.path.abspath(os.path.expanduser(path))).parent / "therapy"
    import platformdirs

    return Path(platformdirs.user_data_path("icpg", appauthor=False)) / "therapy"


def checkpoint_path(folder: Path, session_id: int) -> Path:
    return folder / f"session-{session_id}" / FILE_NAME


def save(folder: Path, point: RecoveryPoint) -> None:
    """Write `point` atomically (raises OSError when the disk cannot take it)."""
    path = checkpoint_path(folder, point.session)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".tmp")
    with open(temporary, "w", encoding="utf-8") as handle:
        handle.write(point.model_dump_json())
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)


def load(folder: Path) -> RecoveryPoint | None:
    """The newest recovery point under `folder` (None when no session was interrupted); an
    unreadable file is logged and skipped."""
    best: RecoveryPoint | None = None
    for path in folder.glob(f"session-*/{FILE_NAME}"):
        try:
            point = RecoveryPoint.model_validate(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            log.error("therapy: recovery point %s not readable (%s); ignored", path, exc)
            continue
        if best is None or point.wall > best.wall:
            best = point
    return best


def clear(folder: Path, session_id: int) -> None:
    """Delete the recovery point of a session that ended (or was given up)."""
    try:
        checkpoint_path(folder, session_id).unlink()
    except FileNotFoundError:
        pass


class Checkpointer:
    """Writes `make`'s recovery point (None: nothing to write) to `folder` every `every_s` s in
    its own thread, until `stop()`. A failed write is logged once per outage.

    The point is taken first, then `recording` (the session's recorder) writes every row up to
    now, then the point is saved: so the file always holds every sample up to the point, and a
    restart replays (from the point's progress) what came after it rather than losing it."""

    def __init__(self, folder: Path, session_id: int, make: "PointSource",
                 recording: "Drainable | None" = None, every_s: float = CHECKPOINT_S) -> None:
        self.folder = folder
        self.session_id = session_id
        self._make = make
        self._recording = recording
        self._every = float(every_s)
        self._stop = threading.Event()
        self._failing = False
        self.write()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"icpg-checkpoint-{session_id}")
        self._thread.start()

    def write(self) -> None:
        """Write one point now."""
        try:
            point = self._make.recovery_point(self.session_id)
            if self._recording is not None:
                self._recording.drain()
            if point is not None:
                save(self.folder, point)
            if self._failing:
                log.warning("therapy: session %d recovery point written again", self.session_id)
            self._failing = False
        except Exception as exc:  # noqa: BLE001 - keep trying; the log says it once
            if not self._failing:
                log.error("therapy: session %d recovery point not written: %s",
                          self.session_id, exc)
            self._failing = True

    def _run(self) -> None:
        while not self._stop.wait(self._every):
            self.write()

    def stop(self, *, keep: bool = False) -> None:
        """Stop writing; delete the point unless `keep` (the service stops: continue later)."""
        self._stop.set()
        self._thread.join(2.0)
        if keep:
            self.write()
        else:
            clear(self.folder, self.session_id)


class Drainable(Protocol):
    """The session's recorder: `drain()` writes every row recorded so far to its file."""

    def drain(self) -> None: ...


class PointSource(Protocol):
    """What `Checkpointer` asks for points: `Controller.recovery_point(session_id)`."""

    def recovery_point(self, session_id: int) -> RecoveryPoint | None: ...


__all__ = ["CHECKPOINT_S", "Checkpointer", "PointSource", "RecoveryPoint", "SavedEntry",
           "SavedMotion", "SavedProgram", "checkpoint_path", "clear", "data_folder_for", "load",
           "save"]
