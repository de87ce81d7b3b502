"""Service settings: one pydantic-settings model, every field overridable by an ICPG_* variable.

`icpg serve` flags override the environment, which overrides the defaults below. The README's
configuration table lists exactly these fields.
"""

from __future__ import annotations

import math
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
    robot: str = Field("iiwa", description="robot profile name (motions.robots)")
    library: str | None = Field(None, description="motion library name; default: the robot's name")
    motion: str | None = Field(
        None, description="motion at start; default: the library's first periodic motion")
    period: float | None = Field(
        None, gt=0, description="period at start in s; default: the motion's nominal period")
    gamma: float | None = Field(
        None, ge=0, description="phase gain at start (0 = AS, >0 = AOS); default: the robot's gains")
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
        None, description="when set, state-changing calls need `Authorization: Bearer <token>`")
    cors_origins: list[str] = Field(
        default_factory=list, description="origins allowed by CORS (JSON list); empty = CORS off")
    history_path: Path = Field(
        Path("icpg-history.sqlite3"), description="SQLite file of accepted commands and refusals")
    record_seconds: float = Field(300.0, gt=0, le=3600, description="length of /api/recording.csv, s")
    record_rate: float = Field(100.0, gt=0, le=10000, description="sample rate of the recording, Hz")
    timing_window_s: float = Field(
        10.0, gt=0, le=600, description="loop timing statistics cover the last this many seconds")
    fault_hold_s: float = Field(
        10.0, ge=0, description="health stays `degraded` this long after the last loop fault, s")
    loop_priority: int = Field(
        0, ge=0, le=99,
        description="SCHED_FIFO real-time priority of the loop thread (1-99; needs CAP_SYS_NICE); "
                    "0 = normal scheduling")
    switch_interval_s: float = Field(
        0.0002, gt=0, le=0.005,
        description="Python GIL switch interval; short so the loop thread wakes on time")
    send_buffer_bytes: int = Field(
        32768, ge=4096, le=16 * 2**20,
        description="kernel send buffer of each connection (SO_SNDBUF, fixed): bounds how many "
                    "stale frames can queue for a slow stream client")
    max_stream_clients: int = Field(
        256, ge=1, description="most websocket stream clients at once (more are refused, code 1013)")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        "info", description="log level of the service and uvicorn")

    @field_validator("period", "gamma")
    @classmethod
    def _finite(cls, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value

    @property
    def dt(self) -> float:
        """Loop period in s."""
        return 1.0 / self.loop_rate
