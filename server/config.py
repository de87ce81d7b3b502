"""Service settings: one pydantic-settings model, every field overridable by an ICPG_* variable.

`icpg serve` flags override the environment, which overrides the defaults below. The settings
table in docs/deployment.md lists exactly these fields.
"""

from __future__ import annotations

import zoneinfo
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything `icpg serve` can be told. Units: s, Hz; paths are filesystem paths."""

    model_config = SettingsConfigDict(env_prefix="ICPG_", extra="forbid", validate_default=True)

    host: str = Field("127.0.0.1", description="address the REST/websocket API binds (loopback by default)")
    port: int = Field(8000, ge=0, le=65535, description="API port (0 picks a free one)")
    console: bool = Field(True, description="start the therapist console (web.console)")
    console_port: int = Field(8080, ge=0, le=65535, description="console port")
    console_host: str = Field(
        "127.0.0.1", description="address the console binds (loopback by default, whatever "
                                 "--host is)")
    console_origins: list[str] = Field(
        default_factory=list,
        description="page origins allowed to open the console's websocket besides its own page "
                    "(JSON list), e.g. https://console.clinic.example behind a proxy")
    console_max_message_bytes: int = Field(
        65536, ge=1024, le=16 * 2**20,
        description="largest websocket message a browser may send to the console, bytes (a "
                    "larger one closes that tab's connection)")
    robot: str = Field("iiwa", description="robot profile name (motions.robots)")
    library: str | None = Field(None, description="motion library name; default: the robot's name")
    start_moving: str | None = Field(
        None, description="play this motion at once at start (for demos and CI); default: none, "
                          "the arm stays still until an operator plays something")
    period: float | None = Field(
        None, gt=0, allow_inf_nan=False, description="period of --start-moving in s; default: the motion's nominal "
                                "period")
    gamma: float | None = Field(
        None, ge=0, allow_inf_nan=False, description="phase gain at start (0 = AS, >0 = AOS); default: the robot's gains")
    max_gamma: float = Field(100.0, gt=0, description="largest gamma a client may set")
    max_period: float = Field(600.0, gt=0, description="longest period a client may set, s")
    loop_rate: float = Field(1000.0, ge=10, le=10000, description="CPG loop rate, Hz (dt = 1/rate)")
    simulate: bool = Field(True, description="run the simulated robot (motions.sim) every loop tick")
    phase_on_switch: Literal["keep", "nearest"] = Field(
        "keep", description="phase after a motion switch or resume: keep it running (the paper), "
                            "or re-anchor at the nearest point of the new cycle (about 1.5 ms of "
                            "loop time per switch for the iiwa)")
    switch_blend_s: float = Field(
        0.0, ge=0, le=10,
        description="blend time of a motion/period switch, hold or resume, s: 0 switches at once "
                    "(the paper; ddq jumps), > 0 blends with a C2 weight so ddq is continuous too")
    converged_threshold: float = Field(
        1e-4, gt=0, description="`converged` is true when the Lyapunov value is below this")
    token: str | None = Field(
        None, description="when set, state-changing calls and reading the history and the "
                          "recording need `Authorization: Bearer <token>`; empty is an error")
    cors_origins: list[str] = Field(
        default_factory=list, description="origins allowed by CORS (JSON list); empty = CORS off")
    history_path: Path | None = Field(
        None, description="SQLite file of the history (accepted commands and refusals); default: "
                          "history.sqlite3 in the user's data folder (~/.local/share/icpg on "
                          "Linux); unused when database_url is set")
    database_url: str | None = Field(
        None, description="database server for the history instead of the SQLite file, a "
                          "SQLAlchemy URL such as postgresql+psycopg://icpg@db.clinic/icpg "
                          "(several stations can share one)")
    station: str | None = Field(
        None, max_length=128,
        description="station name written in every history row; default: the host name")
    history_retention_days: float = Field(
        365.0, ge=0, description="delete this station's history rows older than this many days "
                                 "(at start, then hourly); 0 = keep them")
    history_retention_rows: int = Field(
        0, ge=0, description="keep at most this many history rows of this station; 0 = no limit")
    storage_timeout_s: float = Field(
        5.0, gt=0, le=60, description="longest wait of one history write (SQLite busy timeout, "
                                      "PostgreSQL connect/statement timeouts), s")
    clinic: str = Field("", max_length=120,
                        description="the clinic's name, printed on top of every session report")
    time_zone: str | None = Field(
        None, max_length=64, description="time zone of the dates on reports, an IANA name such as "
                                         "Europe/Rome; default: the host's local time zone")
    record_seconds: float = Field(300.0, gt=0, le=3600, description="length of /api/recording.csv, s")
    record_rate: float = Field(100.0, gt=0, le=10000, description="sample rate of the recording, Hz")
    timing_window_s: float = Field(
        10.0, gt=0, le=600, description="loop timing statistics cover the last this many seconds")
    max_overrun_share: float = Field(
        0.01, ge=0, le=1,
        description="/api/health turns `degraded` when more than this share of the loop's "
                    "periods over its timing window overran (0.01 = 1 in 100; the window "
                    "starts when the service starts serving, and is judged once it holds a "
                    "second of periods)")
    fault_hold_s: float = Field(
        10.0, ge=0, description="health stays `degraded` this long after the last loop fault, s")
    loop_priority: int = Field(
        0, ge=0, le=99,
        description="SCHED_FIFO real-time priority of the runtime process (1-99; needs "
                    "CAP_SYS_NICE), with its memory locked (mlockall) when allowed; 0 = normal "
                    "scheduling")
    loop_nice: int = Field(
        -10, ge=-20, le=19,
        description="niceness of the runtime process under default scheduling (negative: a "
                    "bigger CPU share and earlier wake-ups than the web server; needs root or "
                    "CAP_SYS_NICE, else the niceness stays as it is, with a warning)")
    loop_slice_us: float = Field(
        100.0, ge=0, le=100000,
        description="under default scheduling, ask Linux's EEVDF scheduler (6.12 or newer) for "
                    "this time slice for the loop thread, us: a short slice lets it preempt "
                    "the web server as soon as it wakes (0 = the kernel's default)")
    loop_cpu: int | None = Field(
        None, ge=0, description="pin the runtime process (the loop) to this CPU; default: any")
    loop_spin_us: float = Field(
        0.0, ge=0, le=1000,
        description="the loop sleeps until this many microseconds before each deadline and "
                    "busy-waits the rest (0 = sleep only: measured better on a 2-core machine, "
                    "see bench/bench_load.py --spin-us)")
    runtime_start_timeout_s: float = Field(
        120.0, gt=0, description="how long the runtime process may take to start (the first "
                                 "start may compile the CPG kernel), s")
    switch_interval_s: float = Field(
        0.0002, gt=0, le=0.005,
        description="Python GIL switch interval in the runtime process; short so the loop "
                    "wakes on time when a command is being prepared")
    send_buffer_bytes: int = Field(
        32768, ge=4096, le=16 * 2**20,
        description="kernel send buffer of each connection (SO_SNDBUF, fixed): bounds how many "
                    "stale frames can queue for a slow stream client")
    max_stream_clients: int = Field(
        256, ge=1, description="most websocket stream clients at once (more are refused, code 1013)")
    stream_stall_timeout_s: float = Field(
        20.0, gt=0, le=3600,
        description="a websocket client that takes none of the data waiting for it for this "
                    "long (it stopped reading, or never reads the answer to its close) is "
                    "disconnected and no longer counted, s")
    max_body_bytes: int = Field(
        2**20, ge=1024, le=64 * 2**20,
        description="largest request body, bytes (more is refused with 413 before it is read whole)")
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="host names the API answers to besides loopback names and the bound address "
                    "(`*.example.org` for subdomains, `*` for any); other Host headers get 400 "
                    "(against DNS rebinding)")
    max_connections: int = Field(
        1000, ge=1, description="most connections at once (HTTP and websocket): the one idle "
                                "longest is closed to admit a new one, else the new one gets 503")
    keep_alive_timeout_s: float = Field(
        5.0, gt=0, le=300,
        description="an HTTP connection with no request in flight is closed after this many s")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        "info", description="log level of the service and uvicorn")

    @field_validator("token")
    @classmethod
    def _token_not_empty(cls, value: str | None) -> str | None:
        if value is not None and not value.strip():
            raise ValueError("must not be empty: unset ICPG_TOKEN to run without a token")
        return value

    @field_validator("time_zone")
    @classmethod
    def _known_time_zone(cls, value: str | None) -> str | None:
        if value is None:
            return None
        try:
            zoneinfo.ZoneInfo(value)
        except (zoneinfo.ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"unknown time zone {value!r}: give an IANA name such as "
                             "Europe/Rome, America/New_York or UTC") from None
        return value

    @property
    def dt(self) -> float:
        """Loop period in s."""
        return 1.0 / self.loop_rate
