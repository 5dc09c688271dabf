"""``prepush serve``: the REST API (and the live scene) on uvicorn.

The job store defaults to the user's data directory:
``$XDG_DATA_HOME/prepush/prepush.db`` (``~/.local/share/prepush/prepush.db``), or
``$PREPUSH_DB``; ``--db PATH`` overrides both. Limits come from the environment:
``PREPUSH_MAX_TIME_LIMIT`` (s per plan, default 60), ``PREPUSH_MAX_BATCH`` (plans per
batch, 200), ``PREPUSH_MAX_BODY`` (request bytes, 1 MiB), ``PREPUSH_MAX_QUEUED`` (10000),
and ``PREPUSH_WORKERS`` (planner processes, default: the usable cores). Retention:
``PREPUSH_KEEP_DAYS`` (finished jobs older are deleted, default 30; 0 = keep forever) and
``PREPUSH_MAX_JOBS`` (the oldest finished jobs beyond are deleted, default 100000; 0 = no
cap). ``PREPUSH_ALLOWED_HOSTS`` (comma-separated) adds ``Host`` names the server answers
to besides loopback and ``--host``. Plans run on an
embedded Dask cluster, or on the scheduler at ``--cluster tcp://HOST:PORT`` (or
``$PREPUSH_CLUSTER``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import uvicorn

from server.app import (
    DEFAULT_LIMITS,
    DEFAULT_RETENTION,
    LOOPBACK_HOSTS,
    SceneUnavailableError,
    allowed_hosts,
    create_app,
)

GRACEFUL_SHUTDOWN_S = 2


def default_db_path() -> Path:
    env = os.environ.get("PREPUSH_DB")
    if env:
        return Path(env)
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "prepush" / "prepush.db"


def _env_number(name: str, default, kind=float, zero_means=False):
    """A positive number from the environment; with ``zero_means`` 0 gives None."""
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        value = kind(raw)
    except ValueError:
        raise SystemExit(f"prepush serve: error: {name}={raw!r} is not a number") from None
    if zero_means and value == 0:
        return None
    if value <= 0:
        raise SystemExit(f"prepush serve: error: {name} must be positive")
    return value


class _Server(uvicorn.Server):
    """uvicorn, printing the bound addresses (API, docs, and the scene when the app runs
    one: ``app.state.scene``) and closing event streams on shutdown."""

    def __init__(self, config: uvicorn.Config, app, db: Path, hosts: list[str]):
        super().__init__(config)
        self._app = app
        self._db = db
        self._hosts = hosts

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets)
        if self.should_exit:
            return
        for server in self.servers:
            for sock in server.sockets:
                host, port = sock.getsockname()[:2]
                shown = f"[{host}]" if ":" in host else host
                print(f"prepush: API on http://{shown}:{port}/api", flush=True)
                print(f"prepush: docs on http://{shown}:{port}/docs", flush=True)
                if getattr(self._app.state, "scene", None) is not None:
                    print(f"prepush: scene on http://{shown}:{port}/scene/", flush=True)
        print(f"prepush: job store {self._db}", flush=True)
        host = self.config.host
        if host not in LOOPBACK_HOSTS:
            scene = getattr(self._app.state, "scene", None)
            names = "any Host header" if "*" in self._hosts else ", ".join(self._hosts)
            print(
                f"prepush: warning: listening on {host}; the API has no authentication; "
                f"answering {names} (PREPUSH_ALLOWED_HOSTS lists the names to answer)"
                + (
                    f"; the scene's internal viser server stays on 127.0.0.1:"
                    f"{scene.viser_port}, reached through /scene/"
                    if scene is not None
                    else ""
                ),
                file=sys.stderr,
                flush=True,
            )

    def handle_exit(self, sig, frame) -> None:
        jobs = getattr(self._app.state, "jobs", None)
        if jobs is not None:
            jobs.close_streams_threadsafe()
        super().handle_exit(sig, frame)


def serve(args) -> int:
    """Run the server until interrupted. ``args`` has host, port, db, scenario, no_scene."""
    db = Path(args.db) if getattr(args, "db", None) else default_db_path()
    host = getattr(args, "host", None) or "127.0.0.1"
    port = int(getattr(args, "port", 8000))
    workers = os.environ.get("PREPUSH_WORKERS")
    hosts = allowed_hosts(host, os.environ.get("PREPUSH_ALLOWED_HOSTS"))
    try:
        app = create_app(
            db,
            scene=not getattr(args, "no_scene", False),
            scenario=getattr(args, "scenario", None),
            host=host,
            workers=int(workers) if workers else None,
            cluster=getattr(args, "cluster", None) or os.environ.get("PREPUSH_CLUSTER") or None,
            max_time_limit=_env_number("PREPUSH_MAX_TIME_LIMIT", DEFAULT_LIMITS["max_time_limit"]),
            max_batch=_env_number("PREPUSH_MAX_BATCH", DEFAULT_LIMITS["max_batch"], int),
            max_body=_env_number("PREPUSH_MAX_BODY", DEFAULT_LIMITS["max_body"], int),
            max_queued=_env_number("PREPUSH_MAX_QUEUED", DEFAULT_LIMITS["max_queued"], int),
            keep_days=_env_number(
                "PREPUSH_KEEP_DAYS", DEFAULT_RETENTION["keep_days"], zero_means=True
            ),
            max_jobs=_env_number(
                "PREPUSH_MAX_JOBS", DEFAULT_RETENTION["max_jobs"], int, zero_means=True
            ),
            hosts=hosts,
            keep_alive=_env_number("PREPUSH_SSE_KEEPALIVE", 15.0),
        )
    except SceneUnavailableError as exc:
        print(f"prepush serve: error: {exc}", file=sys.stderr)
        return 2
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        log_level=os.environ.get("PREPUSH_LOG_LEVEL", "info"),
        access_log=os.environ.get("PREPUSH_ACCESS_LOG", "1") != "0",
    )
    server = _Server(config, app, db, hosts)
    server.run()
    return 0 if server.started else 1
