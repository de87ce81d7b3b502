"""The README's REST walk-through runs as written: its `sh` block under "REST essentials", run by
bash against a real service started with the block's own token, every curl answering 2xx with
JSON, and the service in the state the block's comments promise. Only `API=` is pointed at the
test's port (the block's own value, :8000, may be taken on a shared host)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import httpx
import pytest

from tests.server_support import REPO, ServerThread

README = REPO / "README.md"
API_LINE = "API=http://127.0.0.1:8000"


def rest_block() -> str:
    """The first ```sh block after the README's "## REST essentials" heading."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## REST essentials", 1)[1]
    match = re.search(r"```sh\n(.*?)```", section, re.S)
    assert match, "no sh block under REST essentials"
    return match.group(1)


def token_of(block: str) -> str:
    match = re.search(r"^TOKEN=(\S+)", block, re.M)
    assert match, "the block sets no TOKEN"
    return match.group(1)


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_the_readmes_curl_walkthrough_runs_as_written(tmp_path):
    block = rest_block()
    assert block.splitlines()[0] == API_LINE, block.splitlines()[0]
    token = token_of(block)
    with ServerThread(history_path=tmp_path / "h.sqlite3", token=token,
                      start_moving=None).start() as server:
        # every curl prints its HTTP status on a line of its own after the body
        script = ("set -euo pipefail\n"
                  "curl() { command curl -w '\\n@@status %{http_code}\\n' \"$@\"; echo; }\n"
                  + block.replace(API_LINE, f"API={server.base_url}", 1))
        run = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr
        answers = re.findall(r"(.*?)\n@@status (\d+)\n", run.stdout, re.S)
        calls = [line for line in block.splitlines() if line.startswith("curl ")]
        assert len(answers) == len(calls) and len(calls) >= 8, run.stdout[-2000:]
        for (body, status), call in zip(answers, calls):
            assert status.startswith("2"), (call, status, body[:500])
            json.loads(body)                                  # every answer is JSON
        state = httpx.get(f"{server.base_url}/api/state").json()
        assert state["motion"] == "horizontal_circle" and state["period"] == 7
        assert state["gamma"] == 0 and state["station"] == "moving"   # held, then resumed
        history = httpx.get(f"{server.base_url}/api/history", params={"limit": 10},
                            headers={"Authorization": f"Bearer {token}"}).json()["items"]
        assert [i["kind"] for i in history][:4] == ["resume", "hold", "mode", "command"], history
