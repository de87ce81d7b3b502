"""A small Python client of the icpg service, for a robot-side process or a script.

    from icpg.client import ICPGClient

    with ICPGClient("http://127.0.0.1:8000", token=None, name="robot-1") as icpg:
        print(icpg.motions())                        # [{"name": ..., "t_min": ...}, ...]
        icpg.command("horizontal_circle", period=7.0)
        for frame in icpg.stream(rate=100):          # ReferenceFrame, newest first-come
            send_to_robot(frame.q, frame.dq, frame.ddq)   # (n,) arrays: rad, rad/s, rad/s^2
            if frame.gap > 1:                          # loop ticks skipped since the last frame
                ...

Every REST method returns the decoded JSON; a refusal raises `ICPGError` with the HTTP
status, the server's one-line message and its machine-readable details. `stream()` reconnects
by itself (with a short back-off) unless told not to.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import httpx
import numpy as np

from cpg.schema import FRAME_ARRAYS

__all__ = ["ICPGClient", "ICPGError", "ReferenceFrame"]


class ICPGError(Exception):
    """A request the service refused (or could not be reached: status_code 0)."""

    def __init__(self, status_code: int, message: str, detail: Any = None) -> None:
        super().__init__(f"{status_code}: {message}" if status_code else message)
        self.status_code = status_code
        self.message = message
        self.detail = detail


@dataclass(frozen=True)
class ReferenceFrame:
    """One sample of the reference stream (the frame of `cpg.schema`). Arrays shape (n,) unless stated.

    seq: loop tick counter; gap: seq minus the previous frame's seq on this connection (1 when
    nothing was skipped at the loop rate; 0 for the first frame). t, phase: CPG time and phase
    (s). motion, period: the desired motion and its period (s; None for a posture). q, dq, ddq:
    reference position (rad), velocity (rad/s), acceleration (rad/s^2). ee: end-effector
    position, (3,) m. mq, mdq: measured (simulated) position (rad) and velocity (rad/s).
    status: "ok" | "held" | "fault" | "stale" | "dead". station: what the station is doing:
    "still" | "moving" | "stopped" | "settling" | "fault" (the service's docs/safety.md).
    """

    seq: int
    gap: int
    t: float
    phase: float
    motion: str
    period: float | None
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ee: np.ndarray
    mq: np.ndarray
    mdq: np.ndarray
    status: str = "ok"
    station: str = "moving"

    @classmethod
    def from_json(cls, text: str | bytes, previous_seq: int | None = None) -> "ReferenceFrame":
        data = json.loads(text)
        seq = int(data["seq"])
        arrays = {k: np.asarray(data[k], dtype=np.float64) for k in FRAME_ARRAYS}
        return cls(seq=seq, gap=0 if previous_seq is None else seq - previous_seq,
                   t=float(data["t"]), phase=float(data["phase"]), motion=str(data["motion"]),
                   period=None if data["period"] is None else float(data["period"]),
                   status=str(data.get("status", "ok")), station=str(data.get("station", "moving")),
                   **arrays)


class ICPGClient:
    """Client of one icpg service.

    Args:
        base_url: the API, e.g. "http://127.0.0.1:8000".
        token: bearer token for state-changing calls when the service has ICPG_TOKEN set.
        name: shown in the service's history as this client's name (X-ICPG-Client).
        timeout: per-request timeout, s.
    """

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, token: str | None = None,
                 name: str | None = None, timeout: float = 5.0) -> None:
        self.base_url = base_url.rstrip("/")
        headers = {}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        if name:
            headers["X-ICPG-Client"] = name
        self._headers = headers
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    # -- plumbing ----------------------------------------------------------------------
    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "ICPGClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _request(self, method: str, path: str, *, json_body: Any = None, **kwargs: Any) -> httpx.Response:
        if json_body is not None:
            # plain json.dumps (NaN allowed): the server, not the client, judges the values
            kwargs["content"] = json.dumps(json_body)
            kwargs["headers"] = {"content-type": "application/json"}
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise ICPGError(0, f"{method} {self.base_url}{path} failed: {exc}") from exc
        if response.status_code >= 400:
            try:
                body = response.json()
            except ValueError:
                body = {"detail": response.text}
            detail = body.get("detail") if isinstance(body, dict) else body
            message = detail if isinstance(detail, str) else json.dumps(detail)
            raise ICPGError(response.status_code, message, body)
        return response

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        return self._request(method, path, **kwargs).json()

    # -- reading -------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        return self._json("GET", "/api/health")

    def robot(self) -> dict[str, Any]:
        return self._json("GET", "/api/robot")

    def motions(self) -> list[dict[str, Any]]:
        return self._json("GET", "/api/motions")

    def state(self) -> dict[str, Any]:
        return self._json("GET", "/api/state")

    def program(self) -> dict[str, Any]:
        return self._json("GET", "/api/program")

    def history(self, limit: int = 50, offset: int = 0, *, kind: str | None = None,
                accepted: bool | None = None) -> dict[str, Any]:
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if kind is not None:
            params["kind"] = kind
        if accepted is not None:
            params["accepted"] = "true" if accepted else "false"
        return self._json("GET", "/api/history", params=params)

    def recording_csv(self, seconds: float | None = None) -> str:
        params = {} if seconds is None else {"seconds": seconds}
        return self._request("GET", "/api/recording.csv", params=params).text

    # -- commands ------------------------------------------------------------------------
    def command(self, motion: str | None = None, period: float | None = None) -> dict[str, Any]:
        """Switch motion and/or period (s)."""
        body = {k: v for k, v in (("motion", motion), ("period", period)) if v is not None}
        return self._json("POST", "/api/command", json_body=body)

    def set_mode(self, gamma: float) -> dict[str, Any]:
        """gamma = 0: AS (trajectory tracking); gamma > 0: AOS (limit-cycle tracking)."""
        return self._json("PUT", "/api/mode", json_body={"gamma": gamma})

    def hold(self) -> dict[str, Any]:
        return self._json("POST", "/api/hold")

    def resume(self) -> dict[str, Any]:
        return self._json("POST", "/api/resume")

    def start_program(self, entries: list[dict[str, Any]]) -> dict[str, Any]:
        """entries: [{"t": s from now, "motion": name (optional), "period": s (optional)}, ...]."""
        return self._json("POST", "/api/program", json_body={"entries": entries})

    def cancel_program(self) -> dict[str, Any]:
        return self._json("DELETE", "/api/program")

    # -- the stream ----------------------------------------------------------------------
    def stream_url(self, rate: float) -> str:
        parts = urlsplit(self.base_url)
        scheme = "wss" if parts.scheme == "https" else "ws"
        return urlunsplit((scheme, parts.netloc, parts.path + "/ws/reference", f"rate={rate:g}", ""))

    def stream(self, rate: float = 100.0, *, reconnect: bool = True, retry_delay: float = 0.5,
               max_retries: int | None = None, open_timeout: float = 5.0) -> Iterator[ReferenceFrame]:
        """Yield reference frames at `rate` Hz (1 to the loop rate) until the caller stops.

        With `reconnect`, a dropped connection is reopened after `retry_delay` s (at most
        `max_retries` times in a row; None = forever); `gap` then spans the outage. A refusal
        by the server (bad rate: close code 1008) raises ICPGError at once.
        """
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
        from websockets.sync.client import connect

        url = self.stream_url(rate)
        previous_seq: int | None = None
        failures = 0
        while True:
            try:
                with connect(url, open_timeout=open_timeout, additional_headers=self._headers,
                             max_size=2**20) as ws:
                    failures = 0
                    for message in ws:
                        frame = ReferenceFrame.from_json(message, previous_seq)
                        previous_seq = frame.seq
                        yield frame
                    code, reason = ws.close_code, ws.close_reason
            except ConnectionClosed as exc:
                code = exc.rcvd.code if exc.rcvd else None
                reason = exc.rcvd.reason if exc.rcvd else str(exc)
            except (OSError, InvalidHandshake, TimeoutError) as exc:
                code, reason = None, str(exc)
            except InvalidURI as exc:
                raise ICPGError(0, f"bad stream URL {url}: {exc}") from exc
            if code == 1008:
                raise ICPGError(422, f"stream refused: {reason}")
            if not reconnect or (max_retries is not None and failures >= max_retries):
                raise ICPGError(0, f"stream closed (code {code}): {reason}")
            failures += 1
            time.sleep(retry_delay)
