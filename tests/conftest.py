"""Shared fixtures: a real ``prepush serve`` process on a free loopback port.

``serve_process(db, scene=False, ...)`` starts ``prepush serve --host 127.0.0.1 --port
<free> --db <db> [--no-scene]`` in its own session, waits for ``/api/health`` and returns
a :class:`ServerProcess` (``.url``, ``.client()``, ``.stop()``, ``.kill()``, ``.log()``).
The ``server_factory`` fixture starts any number of them and stops all at teardown;
``api_server`` is one API-only server shared by a test module.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from planner.scenario import load_scenario

LOOPBACK = "127.0.0.1"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """For ``make test``'s two processes (``--dist loadgroup``): every file is one group,
    and the browser files together are one, run first. So one process runs the browser
    files in turn while the other runs the rest: two Chromiums never render at once (on
    two cores they slowed each other into timing races), and neither process waits at the
    end for a long file the other left."""
    browser_files = {item.path for item in items if item.get_closest_marker("browser")}
    items.sort(key=lambda item: item.path not in browser_files)
    for item in items:
        group = "browser" if item.path in browser_files else str(item.path)
        item.add_marker(pytest.mark.xdist_group(group))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _prepush_command() -> list[str]:
    script = Path(sys.executable).with_name("prepush")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "planner.cli"]


@dataclass
class ServerProcess:
    url: str
    port: int
    db: Path
    process: subprocess.Popen
    log_path: Path
    _clients: list[httpx.Client] = field(default_factory=list)

    def client(self, timeout: float = 30.0) -> httpx.Client:
        c = httpx.Client(base_url=self.url, timeout=timeout)
        self._clients.append(c)
        return c

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 15.0) -> int:
        """Graceful stop (SIGTERM, like Ctrl-C); kills the process group if it hangs."""
        self._close_clients()
        if self.running:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self._kill_group()
        self._reap_group()
        return self.process.returncode

    def kill(self) -> None:
        """SIGKILL the server process alone (a crash); its planner workers notice and exit."""
        self._close_clients()
        if self.running:
            self.process.kill()
            self.process.wait(10)
        self._reap_group()

    def _close_clients(self) -> None:
        for c in self._clients:
            with contextlib.suppress(Exception):
                c.close()
        self._clients.clear()

    def _kill_group(self) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(10)

    def _reap_group(self, timeout: float = 10.0) -> None:
        """Wait for the session's other processes (planner workers) to exit, then kill
        whatever is left of the group this fixture created."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not _live_members(self.process.pid):
                return
            time.sleep(0.05)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGKILL)


def _live_members(pgid: int) -> list[int]:
    """Processes of group ``pgid`` that are not zombies (exited, waiting to be reaped)."""
    try:
        os.killpg(pgid, 0)
    except (ProcessLookupError, PermissionError):
        return []
    if not Path("/proc").is_dir():
        return [pgid]
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...; comm may hold spaces and parentheses.
        fields = text[text.rindex(")") + 2 :].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def serve_process(
    db: Path,
    *,
    scene: bool = False,
    scenario: str | None = None,
    env: dict[str, str] | None = None,
    extra_args: list[str] | None = None,
    log_path: Path | None = None,
    timeout: float = 60.0,
    attempts: int = 3,
    command: list[str] | None = None,
    cwd: Path | None = None,
) -> ServerProcess:
    """Start ``prepush serve`` on a free loopback port and wait until it answers
    (``command``: another ``prepush``, such as an installed wheel's; ``cwd``: where)."""
    log_path = log_path or Path(str(db) + f".{time.monotonic_ns()}.log")
    full_env = {**os.environ, "PREPUSH_ACCESS_LOG": "0", "PYTHONUNBUFFERED": "1", **(env or {})}
    last_error = ""
    for _ in range(attempts):
        port = free_port()
        cmd = [
            *(command or _prepush_command()),
            "serve",
            "--host",
            LOOPBACK,
            "--port",
            str(port),
            "--db",
            str(db),
        ]
        if not scene:
            cmd.append("--no-scene")
        if scenario is not None:
            cmd += ["--scenario", scenario]
        cmd += extra_args or []
        with open(log_path, "ab") as log:
            proc = subprocess.Popen(
                cmd,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=full_env,
                cwd=cwd,
                start_new_session=True,
            )
        server = ServerProcess(f"http://{LOOPBACK}:{port}", port, Path(db), proc, log_path)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and server.running:
            try:
                r = httpx.get(f"{server.url}/api/health", timeout=2.0)
                if r.status_code == 200:
                    health = r.json()
                    if health["workers_ready"] == health["workers"]:
                        return server
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        last_error = server.log()[-3000:]
        server.stop()
        if "address already in use" not in last_error.lower():
            break
    raise RuntimeError(f"prepush serve did not come up; its log:\n{last_error}")


@pytest.fixture
def server_factory(tmp_path):
    """``start(db=None, **kwargs) -> ServerProcess``; every server is stopped at teardown."""
    started: list[ServerProcess] = []

    def start(db: Path | None = None, **kwargs) -> ServerProcess:
        server = serve_process(db or tmp_path / "jobs.db", **kwargs)
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


@pytest.fixture(scope="module")
def api_server(tmp_path_factory):
    """One API-only server (2 planner workers) shared by the tests of a module."""
    db = tmp_path_factory.mktemp("api") / "jobs.db"
    server = serve_process(db, env={"PREPUSH_WORKERS": "2"})
    yield server
    server.stop()


@pytest.fixture
def api(api_server):
    """An httpx client on ``api_server``."""
    with httpx.Client(base_url=api_server.url, timeout=30.0) as client:
        yield client


# ----------------------------------------------------------------------------- helpers

CHROMIUM_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)
"""Headless Debian chromium as root on a machine with no network but loopback."""


# ----------------------------------------------------------------------------- browser


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def _unavailable(reason: str):
    if _in_ci():
        pytest.fail(f"browser test cannot run in CI: {reason}")
    pytest.skip(reason)


def chromium_path() -> str:
    """Debian's chromium (``PREPUSH_CHROMIUM`` overrides); never a downloaded browser."""
    for candidate in (
        os.environ.get("PREPUSH_CHROMIUM"),
        shutil.which("chromium"),
        "/usr/bin/chromium",
    ):
        if candidate and Path(candidate).exists():
            return candidate
    _unavailable("no chromium found (apt-get install chromium, or set PREPUSH_CHROMIUM)")
    raise AssertionError("unreachable")


@pytest.fixture(scope="module")
def browser():
    executable = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("playwright for Python is not installed")
    with sync_playwright() as p:
        try:
            b = p.chromium.launch(
                executable_path=executable, headless=True, args=list(CHROMIUM_FLAGS)
            )
        except Exception as exc:  # the browser is there but does not start
            _unavailable(f"chromium at {executable} did not start: {exc}")
        yield b
        b.close()


@pytest.fixture(autouse=True)
def _close_pages(request):
    """A browser test's pages close when it ends: an open viser page keeps rendering (a
    fifth of a core each in software WebGL), which slowed the module's later tests."""
    yield
    if "browser" in request.fixturenames:
        for context in request.getfixturevalue("browser").contexts:
            context.close()


CHECK_ARGS = ("--pose", "0", "0", "0", "--motion", "0.001", "0", "0")
"""``prepush check`` arguments for a 1 mm push along +x from the start pose."""


def run_prepush(*args: str, check: bool = False) -> subprocess.CompletedProcess:
    """The ``prepush`` command in a subprocess (``python -m planner.cli``), text output."""
    return subprocess.run(
        [sys.executable, "-m", "planner.cli", *args], capture_output=True, text=True, check=check
    )


# Plain functions for API tests (``from conftest import wait_for_job, read_events``).

FINAL = {"done", "failed", "cancelled", "interrupted", "refused"}
QUICK = "square-prism-offset-high-friction"
"""A built-in that plans in milliseconds."""
UNREACHABLE_GOAL = [0.02, 0.0, 0.0]


def _bottom_pusher_only() -> dict:
    spec = load_scenario(QUICK).spec.model_dump(mode="json")
    spec["name"] = "square-prism-bottom-pusher-only"
    spec["pushers"] = [p for p in spec["pushers"] if p["name"] == "bottom"]
    # The job machinery needs a tree that keeps growing: the paper's point model of the
    # earlier 6 mm / 9 N patch (pivots on sticking points), without the hold demand.
    spec["fingers"].update(model="points", radius=0.006, grip_force=9.0)
    spec["planner"]["hold_margin"] = None
    return spec


UNREACHABLE_SCENARIO = _bottom_pusher_only()
UNREACHABLE = {"scenario": UNREACHABLE_SCENARIO, "goal": UNREACHABLE_GOAL}
"""A request whose goal keeps the grasp but cannot be reached, so the planner runs its
whole budget while its tree grows: the bottom pusher alone lifts the object (and pivots
it) but cannot carry it 20 mm sideways, and nothing can lower it again. (A goal off the
object would be refused at once, without planning.)"""


def wait_for_job(client: httpx.Client, job_id: str, statuses=FINAL, timeout: float = 60.0):
    """Poll GET /api/plans/{id} until its status is in ``statuses``; returns the job."""
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/api/plans/{job_id}").raise_for_status().json()
        if job["status"] in statuses:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s")
        time.sleep(0.05)


def wait_for_batch(client: httpx.Client, batch_id: str, timeout: float = 240.0) -> dict:
    """Poll GET /api/batches/{id} until every item has finished; returns the batch."""
    deadline = time.monotonic() + timeout
    while True:
        batch = client.get(f"/api/batches/{batch_id}").raise_for_status().json()
        if batch["summary"]["all_finished"]:
            return batch
        assert time.monotonic() < deadline, batch["summary"]
        time.sleep(0.1)


def health(server, **params) -> dict:
    """``/api/health``'s answer (``params``: its query, ``lag_since`` for one)."""
    r = httpx.get(f"{server.url}/api/health", params=params, timeout=60)
    assert r.status_code == 200, r.text
    return r.json()


def loop_lag_since(server, tick: int) -> float:
    """The server's own worst event-loop lag since its probe's ``tick``, ms (not this
    client's timings, which a loaded machine inflates)."""
    time.sleep(0.2)  # a few probe ticks: a stall just ended is recorded
    loop = health(server, lag_since=tick)["loop"]
    assert loop["tick"] > tick and loop["worst_since_ms"] is not None, loop
    return loop["worst_since_ms"]


def read_events(client: httpx.Client, path: str, timeout: float = 60.0) -> list[tuple[str, dict]]:
    """Read a server-sent event stream to its end: [(event, data), ...]."""
    import json

    events: list[tuple[str, dict]] = []
    name, data = None, []
    with client.stream("GET", path, timeout=timeout) as r:
        assert r.status_code == 200, r.read()
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line == "":
                if name is not None:
                    events.append((name, json.loads("\n".join(data))))
                name, data = None, []
            elif line.startswith("event:"):
                name = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())
    return events
