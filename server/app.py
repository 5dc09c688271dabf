"""The FastAPI application: the REST API under ``/api``, the job manager, the scene.

``create_app(db_path, scene=False)`` builds the app; its lifespan opens the SQLite job
store, starts the planner worker processes and (with ``scene=True``) the live Viser scene
from :mod:`server.scene`. ``app.state.jobs`` is the :class:`~server.workers.JobManager`,
whose ``engine`` (:mod:`server.engine`, Dask) runs every plan.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import threading
from importlib import metadata
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, FastAPI, File, Form, Header, Query, Request, UploadFile
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from fastapi_offline import FastAPIOffline
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from planner.mechanics.stable_push import StablePushModel
from planner.mesh import MAX_MESH_BYTES, mesh_options, scenario_from_mesh
from planner.plan import Plan
from planner.scenario import ScenarioError, ScenarioSpec, builtin_names
from server.batches import router as batches_router
from server.jobs import JobStore
from server.loop_lag import LoopLag
from server.models import (
    FINAL_STATUSES,
    Batch,
    BatchRequest,
    BatchSubmitted,
    CheckRequest,
    CheckResponse,
    ErrorResponse,
    FromMeshResponse,
    Health,
    InputError,
    Job,
    JobList,
    JobStatus,
    JobSubmitted,
    PlanRequest,
    ScenarioList,
    ScenarioSummary,
    apply_overrides,
    builtin_scenario,
    prepare_rows,
    resolve_scenario,
)
from server.sse import KEEP_ALIVE_S, EventStreams
from server.validation import (
    add_body_schemas,
    field_errors,
    json_body,
    validated,
)
from server.web_pages import WEB_DIR
from server.workers import JobManager, QueueFullError

log = logging.getLogger("uvicorn.error")


DEFAULT_RETENTION: dict[str, Any] = {"keep_days": 30.0, "max_jobs": 100_000}
DEFAULT_LIMITS = {
    "max_time_limit": 60.0,
    "max_batch": 200,
    "max_body": 1 << 20,
    "max_queued": 10_000,
    "max_mesh": MAX_MESH_BYTES,
}
MESH_ROUTE = "/api/scenarios/from-mesh"
MULTIPART_OVERHEAD = 64 << 10

_ERRORS = {
    400: {"model": ErrorResponse, "description": "Malformed request (or a Host not served)."},
    404: {"model": ErrorResponse, "description": "No such resource."},
    422: {"model": ErrorResponse, "description": "Invalid input: the fields and reasons."},
}
_BODY_ERRORS = {
    413: {"model": ErrorResponse, "description": "Request body too large."},
    415: {"model": ErrorResponse, "description": "The body is not application/json."},
}
_LOCATION = {"Location": {"description": "The new resource's URL.", "schema": {"type": "string"}}}
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
_JOB_ID = Annotated[str, PathParam(min_length=1, max_length=64, description="Job id.")]
_BATCH_ID = Annotated[str, PathParam(min_length=1, max_length=64, description="Batch id.")]


class SceneUnavailableError(RuntimeError):
    """``scene=True`` but :mod:`server.scene` cannot be imported."""


# ============================================================================ errors


def _error(status: int, kind: str, errors: list[tuple[str | None, str]]) -> JSONResponse:
    body = {"error": kind, "detail": [{"field": f, "reason": r} for f, r in errors]}
    return JSONResponse(body, status_code=status)


def _validation_errors(exc: RequestValidationError) -> list[tuple[str | None, str]]:
    """Path and query parameters (bodies go through :func:`server.validation.validated`)."""
    return field_errors(list(exc.errors()))


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        return _error(422, "invalid request", _validation_errors(exc))

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError):
        return _error(exc.status, exc.kind, exc.errors)

    @app.exception_handler(QueueFullError)
    async def _full(request: Request, exc: QueueFullError):
        return _error(429, "too many queued plans", [(None, str(exc))])

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        kind = {
            400: "malformed request",
            404: "not found",
            405: "method not allowed",
            413: "request body too large",
            415: "unsupported media type",
        }.get(exc.status_code, "error")
        response = _error(exc.status_code, kind, [(None, str(exc.detail))])
        for k, v in (exc.headers or {}).items():
            response.headers[k] = v
        return response


class BodyLimitMiddleware:
    """Refuse request bodies over ``limit`` bytes (``path_limits`` for some paths) with a
    413 that says so (JSON)."""

    def __init__(self, app: ASGIApp, limit: int, path_limits: dict[str, int] | None = None):
        self.app = app
        self.default = limit
        self.path_limits = path_limits or {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.path_limits.get(scope.get("path", ""), self.default)
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None:
            try:
                too_big = int(length) > limit
            except ValueError:
                too_big = False
            if too_big:
                await self._refuse(scope, receive, send, limit, int(length))
                return
        # Read the body (bounded), then hand it on.
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                # Disconnected before the body was complete.
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await self._refuse(scope, receive, send, limit, None)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, scope, receive, send, limit: int, length: int | None) -> None:
        got = f"{length} bytes" if length is not None else "more than that"
        response = _error(
            413,
            "request body too large",
            [("body", f"the body may be at most {limit} bytes; got {got}")],
        )
        response.headers["connection"] = "close"
        await response(scope, receive, send)


class HostAllowListMiddleware:
    """Answer only requests whose ``Host`` is one this server is reached by (a web page
    that rebinds its own DNS name to 127.0.0.1 otherwise reaches a loopback server). A 400
    in the error shape; a websocket is closed before it opens."""

    def __init__(self, app: ASGIApp, hosts: list[str]):
        self.app = app
        self.hosts = {h.lower().strip("[]") for h in hosts}
        self.any = "*" in self.hosts

    @staticmethod
    def host_name(value: str) -> str:
        value = value.strip().lower()
        if value.startswith("["):  # [::1]:8000
            return value[1 : value.find("]")] if "]" in value else value
        return value.rsplit(":", 1)[0] if value.count(":") == 1 else value

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.any or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        raw = dict(scope.get("headers") or []).get(b"host", b"").decode("latin-1")
        if self.host_name(raw) in self.hosts:
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        reason = (
            f"this server answers to {', '.join(sorted(self.hosts))}, not {raw[:100]!r} "
            "(start it with --host NAME, or set PREPUSH_ALLOWED_HOSTS, to add a name)"
        )
        await _error(400, "host not allowed", [("header.host", reason)])(scope, receive, send)


def allowed_hosts(host: str, extra: str | None = None) -> list[str]:
    """Loopback names, the address the server binds (unless it is every interface, where
    any name goes unless ``extra``, PREPUSH_ALLOWED_HOSTS, lists them) and ``extra``."""
    names = list(LOOPBACK_HOSTS)
    listed = [h.strip() for h in (extra or "").split(",") if h.strip()]
    if host in ("0.0.0.0", "::", ""):
        return names + listed if listed else ["*"]
    return [*names, host, *listed]


# ============================================================================ helpers


def _clean(value: Any) -> Any:
    """JSON-safe: non-finite floats become None, numpy values become Python ones."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_MODELS: collections.OrderedDict[str, StablePushModel] = collections.OrderedDict()
_MODELS_LOCK = threading.Lock()
_MODELS_MAX = 64


_NOT_MECHANICS = {"name", "description", "notes", "start", "goal", "planner"}


def _model_for(scenario, *, to_refuse: bool = False) -> StablePushModel:
    """The mechanics of a scenario, cached by its document (``check`` does not mutate the
    model, so threads share it). ``to_refuse``: only to see whether they can be built, so
    cached by the mechanics' part of the document (a batch of goals builds them once)."""
    key = scenario.spec.model_dump_json(exclude=_NOT_MECHANICS if to_refuse else None)
    key = ("refuse:" if to_refuse else "") + key
    with _MODELS_LOCK:
        model = _MODELS.get(key)
        if model is not None:
            _MODELS.move_to_end(key)
            return model
    model = StablePushModel(scenario)
    with _MODELS_LOCK:
        _MODELS[key] = model
        while len(_MODELS) > _MODELS_MAX:
            _MODELS.popitem(last=False)
    return model


def _mechanics_of(scenario, field: str = "scenario", to_refuse: bool = False) -> StablePushModel:
    """The scenario's mechanics, or an :class:`InputError` saying why they cannot be
    built (the same refusal for ``check``, ``plans`` and ``batches``)."""
    try:
        return _model_for(scenario, to_refuse=to_refuse)
    except Exception as exc:  # a scenario that passes its schema but not the mechanics
        log.warning("mechanics refused a scenario", exc_info=True)
        raise InputError(
            [(field, f"the mechanics cannot use this scenario: {_shorten(exc)}")]
        ) from None


def _shorten(exc: BaseException, limit: int = 300) -> str:
    text = str(exc) or type(exc).__name__
    return text if len(text) <= limit else text[:limit] + "…"


def _check(body: CheckRequest) -> dict[str, Any]:
    scenario = resolve_scenario(body.scenario)
    changes = body.model_dump(exclude_none=True, exclude={"scenario", "pose", "motion"})
    scenario = apply_overrides(scenario, changes)
    model = _mechanics_of(scenario)
    try:
        answer = model.check(np.asarray(body.pose, dtype=float), np.asarray(body.motion, float))
    except Exception as exc:  # inputs that pass the schema but the mechanics refuse
        log.warning("check failed", exc_info=True)
        raise InputError(
            [("motion", f"the mechanics could not evaluate this motion: {_shorten(exc)}")]
        ) from None
    return _clean(answer.to_dict())


def _prepare(scenario, items, limits, prefix, *, record_refused=False) -> list[dict[str, Any]]:
    """Rows to queue, each scenario validated and its mechanics built (what ``check``
    refuses is refused here too, up front); ``record_refused``: see
    :func:`server.models.prepare_rows`."""
    return prepare_rows(
        scenario,
        items,
        max_time_limit=limits["max_time_limit"],
        field_prefix=prefix,
        check=lambda sc, pre: _mechanics_of(sc, field=f"{pre}scenario", to_refuse=True),
        record_refused=record_refused,
    )


def _job_response(job: dict[str, Any]) -> dict[str, Any]:
    job = dict(job)
    job.setdefault("plan", None)
    job["progress"] = {**{"iteration": 0, "nodes": 0, "elapsed": 0.0}, **job["progress"]}
    return job


def _not_found(what: str, field: str, value: str) -> InputError:
    return InputError([(field, f"no {what} with id {value!r}")], status=404, kind="not found")


# ============================================================================ routes


def _api_router() -> APIRouter:
    api = APIRouter(prefix="/api", responses=_ERRORS)

    def manager(request: Request) -> JobManager:
        return request.app.state.jobs

    # ------------------------------------------------------------------ misc

    @api.get("/health", response_model=Health, tags=["server"])
    async def health(
        request: Request,
        lag_since: Annotated[
            int | None,
            Query(
                ge=0,
                le=2**53,
                description="A `loop.tick` from an earlier answer: `loop.worst_since_ms` is "
                "then the worst event-loop lag since that tick.",
            ),
        ] = None,
    ) -> dict[str, Any]:
        jobs = manager(request)
        try:
            version = metadata.version("prepush")
        except metadata.PackageNotFoundError:
            version = "unknown"
        return {
            "status": "ok",
            "version": version,
            "db": str(jobs.store.path),
            "db_bytes": jobs.store.size_bytes(),
            "limits": request.app.state.limits,
            "retention": request.app.state.retention,
            "loop": request.app.state.loop_lag.report(lag_since),
            **jobs.stats(),
        }

    @api.get("/scenarios", response_model=ScenarioList, tags=["scenarios"])
    def scenarios() -> dict[str, Any]:
        out = []
        for name in builtin_names():
            spec = builtin_scenario(name).spec
            out.append(
                ScenarioSummary(
                    name=spec.name,
                    description=spec.description,
                    pushers=[p.name for p in spec.pushers],
                    start=spec.start,
                    goal=spec.goal,
                )
            )
        return {"scenarios": out}

    @api.get("/scenarios/{name}", response_model=ScenarioSpec, tags=["scenarios"])
    def scenario(
        name: Annotated[str, PathParam(min_length=1, max_length=128)],
    ) -> ScenarioSpec:
        if name not in builtin_names():
            raise InputError(
                [("path.name", f"no built-in scenario named {name!r}")],
                status=404,
                kind="not found",
            )
        return builtin_scenario(name).spec

    @api.post(
        "/scenarios/from-mesh",
        response_model=FromMeshResponse,
        tags=["scenarios"],
        summary="A scenario from a mesh of the part (STL, OBJ, PLY)",
    )
    async def scenario_from_mesh_upload(
        request: Request,
        file: Annotated[UploadFile, File(description="The part's mesh: .stl, .obj or .ply.")],
        units: Annotated[Literal["m", "mm"], Form(description="The file's length unit.")] = "m",
        density: Annotated[float | None, Form(description="kg/m^3 (or mass).")] = None,
        mass: Annotated[float | None, Form(description="kg (or density).")] = None,
        grasp_axis: Annotated[
            Literal["x", "y", "z"], Form(description="Mesh axis the fingers squeeze along.")
        ] = "y",
        offset: Annotated[float, Form(description="Section plane from the COM along Y, m.")] = 0.0,
    ) -> dict[str, Any]:
        """The same as ``prepush scenario from-mesh``: the section through the grasp as the
        profile, mass properties from the mesh, pushers on the long straight edges. Nothing
        is stored; the answer's ``report.warnings`` say what was assumed."""
        values = {"units": units, "density": density, "mass": mass}
        values |= {"grasp_axis": grasp_axis, "offset": offset}
        limit = request.app.state.limits["max_mesh"]
        try:
            options = mesh_options({k: v for k, v in values.items() if v is not None})
            data = await file.read(limit + 1)
            async with request.app.state.mesh_slots:  # a few at a time, off the event loop
                made = await asyncio.to_thread(
                    scenario_from_mesh, data, file.filename or "mesh", options, limit
                )
        except ScenarioError as exc:
            raise InputError(exc.errors, kind="invalid mesh") from None
        except Exception as exc:  # a file that passes the checks but trimesh cannot section
            log.warning("from-mesh failed", exc_info=True)
            reason = f"the mesh could not be processed ({type(exc).__name__}: {exc})"
            raise InputError([("file", reason)], kind="invalid mesh") from None
        finally:
            await file.close()
        return {"scenario": made.scenario.spec, "report": made.report}

    # ------------------------------------------------------------------ check

    @api.post(
        "/check",
        response_model=CheckResponse,
        responses=_BODY_ERRORS,
        openapi_extra=json_body(CheckRequest),
        tags=["mechanics"],
    )
    async def check(request: Request) -> dict[str, Any]:
        """Is the motion from the pose a stable push? The answer of ``prepush check``."""
        return await validated(request, CheckRequest, _check)

    # ------------------------------------------------------------------ plans

    @api.post(
        "/plans",
        status_code=202,
        response_model=JobSubmitted,
        responses={
            202: {"description": "Queued.", "headers": _LOCATION},
            429: {"model": ErrorResponse, "description": "Queue full."},
            **_BODY_ERRORS,
        },
        openapi_extra=json_body(PlanRequest),
        tags=["plans"],
    )
    async def submit_plan(request: Request, response: Response):
        """Queue a plan; follow it at ``/api/plans/{id}`` or ``/api/plans/{id}/events``."""
        limits = request.app.state.limits

        def prepare(body: PlanRequest) -> list[dict[str, Any]]:
            scenario = resolve_scenario(body.scenario)
            changes = body.model_dump(exclude_none=True, exclude={"scenario"})
            return _prepare(scenario, [changes], limits, None)

        rows = await validated(request, PlanRequest, prepare)
        jobs = manager(request)
        _, ids = jobs.submit_prepared(rows[0]["scenario_name"], rows)
        job = jobs.get(ids[0], with_plan=False)
        assert job is not None
        url = f"/api/plans/{ids[0]}"
        response.headers["Location"] = url
        return {"id": ids[0], "status": job["status"], "url": url, "events": f"{url}/events"}

    @api.get("/plans", response_model=JobList, tags=["plans"])
    async def list_plans(
        request: Request,
        status: Annotated[JobStatus | None, Query(description="Only jobs in this state.")] = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    ) -> dict[str, Any]:
        """The most recent jobs first (without their plans)."""
        jobs = manager(request).list(status=status, limit=limit)
        return {"jobs": [_job_response(j) for j in jobs]}

    @api.get("/plans/{job_id}", response_model=Job, tags=["plans"])
    async def get_plan(job_id: _JOB_ID, request: Request) -> dict[str, Any]:
        """Status, progress, and the plan once done."""
        job = manager(request).get(job_id)
        if job is None:
            raise _not_found("plan job", "path.job_id", job_id)
        return _job_response(job)

    def _stored_plan(request: Request, job_id: str) -> str:
        """The stored plan document of a job (404: no such job; 409: no plan yet)."""
        jobs = manager(request)
        job = jobs.get(job_id, with_plan=False)
        if job is None:
            raise _not_found("plan job", "path.job_id", job_id)
        text = jobs.store.plan_json(job_id)
        if text is None:
            raise InputError(
                [("path.job_id", f"job {job_id!r} has no plan (status {job['status']})")],
                status=409,
                kind="no plan",
            )
        return text

    @api.get(
        "/plans/{job_id}/plan",
        response_model=Plan,
        responses={409: {"model": ErrorResponse, "description": "No plan yet."}},
        tags=["plans"],
    )
    async def get_plan_document(job_id: _JOB_ID, request: Request) -> Response:
        """Only the plan document (the file ``prepush plan --out`` writes)."""
        text = _stored_plan(request, job_id)
        return Response(text, media_type="application/json")

    @api.get(
        "/plans/{job_id}/replay.html",
        responses={
            200: {"content": {"text/html": {}}, "description": "One offline HTML file."},
            404: {"model": ErrorResponse, "description": "No such job."},
            409: {"model": ErrorResponse, "description": "No plan yet."},
            503: {
                "model": ErrorResponse,
                "description": "Every replay slot is busy and its queue full (Retry-After).",
            },
        },
        tags=["plans"],
    )
    async def get_plan_replay(job_id: _JOB_ID, request: Request) -> Response:
        """The plan's 3D playback as one self-contained HTML file that opens offline
        (viser's scene serializer; the same file as ``prepush plan --html``). Replays are
        built a few at a time; when the queue for them is full the answer is a 503 with
        ``Retry-After``."""
        from server.replay_html import ReplayBusy, replay_html_async

        text = _stored_plan(request, job_id)
        try:
            html = await replay_html_async(Plan.model_validate_json(text))
        except ReplayBusy as exc:
            response = _error(503, "busy", [(None, str(exc))])
            response.headers["Retry-After"] = str(exc.retry_after_s)
            return response
        return HTMLResponse(html)

    @api.get(
        "/plans/{job_id}/events",
        response_class=StreamingResponse,
        responses={
            200: {
                "description": "Server-sent events: status, running, tree (edges in "
                "batches), progress, best, done.",
                "content": {"text/event-stream": {"schema": {"type": "string"}}},
            }
        },
        tags=["plans"],
    )
    async def plan_events(
        job_id: _JOB_ID,
        request: Request,
        last_event_id: Annotated[
            str | None,
            Header(max_length=64, description="Resume after this event (sent by EventSource)."),
        ] = None,
    ) -> StreamingResponse:
        """Server-sent events while the job runs; a finished job gives status and done.
        Every event has an ``id``; reconnecting with ``Last-Event-ID`` within 30 s resumes
        right after it (else the stream starts over with a ``status`` snapshot)."""
        stream = request.app.state.streams.open(manager(request), job_id, last_event_id)
        if stream is None:
            raise _not_found("plan job", "path.job_id", job_id)
        return StreamingResponse(
            stream,
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @api.delete(
        "/plans/{job_id}",
        response_model=Job,
        responses={
            202: {"model": Job, "description": "Cancel sent; the job is still stopping."},
            204: {"description": "The finished job was deleted, its plan with it."},
        },
        tags=["plans"],
    )
    async def delete_plan(job_id: _JOB_ID, request: Request, response: Response):
        """Cancel a queued or running job (waits up to 2 s for it to stop; the job stays,
        cancelled); delete a finished one, plan and all (204)."""
        jobs = manager(request)
        job = jobs.get(job_id, with_plan=False)
        if job is None:
            raise _not_found("plan job", "path.job_id", job_id)
        if job["status"] in FINAL_STATUSES:
            await asyncio.to_thread(jobs.store.delete, job_id)
            return Response(status_code=204)
        jobs.cancel(job_id)
        if not await jobs.wait(job_id, timeout=2.0):
            response.status_code = 202
        job = jobs.get(job_id)
        assert job is not None
        return _job_response(job)

    # ------------------------------------------------------------------ batches

    @api.post(
        "/batches",
        status_code=202,
        response_model=BatchSubmitted,
        responses={
            202: {"description": "Queued.", "headers": _LOCATION},
            429: {"model": ErrorResponse, "description": "Queue full."},
            **_BODY_ERRORS,
        },
        openapi_extra=json_body(BatchRequest),
        tags=["batches"],
    )
    async def submit_batch(request: Request, response: Response):
        """Many plans at once: ``items`` (overrides each), ``goals``, or a ``grid``."""
        limits = request.app.state.limits

        def prepare(body: BatchRequest) -> tuple[str, list[dict[str, Any]], dict[str, Any]]:
            size = body.size()
            kind = "items" if body.items is not None else "goals" if body.goals else "grid"
            if size > limits["max_batch"]:
                raise InputError(
                    [
                        (
                            kind,
                            f"a batch of {size} plans exceeds this server's maximum of "
                            f"{limits['max_batch']}",
                        )
                    ]
                )
            scenario = resolve_scenario(body.scenario)
            # The common overrides first: their errors name the top-level field. An item
            # whose start or goal the grasp cannot keep is recorded as refused (a sweep's
            # answer for that cell), not an error of the batch, unless every item is.
            common_refusal = None
            try:
                _prepare(scenario, [body.common_changes()], limits, None)
            except InputError as exc:
                if exc.rest_pose is None:
                    raise
                common_refusal = exc
            try:
                rows = _prepare(
                    scenario,
                    body.item_changes(),
                    limits,
                    lambda i: f"{kind}.{i}.",
                    record_refused=True,
                )
            except InputError as exc:
                raise (common_refusal if exc.rest_pose and common_refusal else exc) from None
            return scenario.name, rows, body.model_dump(mode="json", exclude_none=True)

        name, rows, request_doc = await validated(request, BatchRequest, prepare)
        batch_id, ids = manager(request).submit_prepared(name, rows, batch_request=request_doc)
        url = f"/api/batches/{batch_id}"
        response.headers["Location"] = url
        return {"id": batch_id, "size": len(ids), "jobs": ids, "url": url}

    @api.get("/batches/{batch_id}", response_model=Batch, tags=["batches"])
    async def get_batch(batch_id: _BATCH_ID, request: Request) -> dict[str, Any]:
        """Per-item status and results, and a summary."""
        batch = manager(request).get_batch(batch_id)
        if batch is None:
            raise _not_found("batch", "path.batch_id", batch_id)
        return _batch_response(batch)

    @api.delete(
        "/batches/{batch_id}",
        response_model=Batch,
        responses={204: {"description": "The finished batch was deleted, jobs and all."}},
        tags=["batches"],
    )
    async def delete_batch(batch_id: _BATCH_ID, request: Request):
        """Cancel every item not finished yet; a batch whose items are all finished is
        deleted, with its jobs and plans (204)."""
        jobs = manager(request)
        batch = jobs.get_batch(batch_id)
        if batch is None:
            raise _not_found("batch", "path.batch_id", batch_id)
        if all(item["status"] in FINAL_STATUSES for item in batch["items"]):
            if await asyncio.to_thread(jobs.store.delete_batch, batch_id):
                return Response(status_code=204)
        batch = jobs.cancel_batch(batch_id)
        assert batch is not None
        return _batch_response(batch)

    return api


def _batch_response(batch: dict[str, Any]) -> dict[str, Any]:
    items = []
    by_status: dict[str, int] = {}
    times = []
    found = 0
    done = 0
    for job in batch["items"]:
        s = job["summary"] or {}
        by_status[job["status"]] = by_status.get(job["status"], 0) + 1
        if job["status"] in ("done", "refused"):  # a refused item: the regrasp fails there
            done += 1
            found += bool(s.get("found"))
            if s.get("planning_time_s") is not None:
                times.append(float(s["planning_time_s"]))
        items.append(
            {
                **s,
                "index": job["batch_index"],
                "job_id": job["id"],
                "status": job["status"],
                "overrides": job["overrides"],
                "error": job["error"],
                "attempts": job["attempts"],
            }
        )
    finished = sum(v for k, v in by_status.items() if k in FINAL_STATUSES)
    return {
        "id": batch["id"],
        "scenario": batch["scenario_name"],
        "created_at": batch["created_at"],
        "size": batch["size"],
        "items": items,
        "summary": {
            "total": len(items),
            "finished": finished,
            "by_status": by_status,
            "found": found,
            "success_rate": found / done if done else None,
            "median_planning_time_s": float(np.median(times)) if times else None,
            "mean_planning_time_s": float(np.mean(times)) if times else None,
            "all_finished": finished == len(items),
        },
    }


# ============================================================================ the app


def create_app(
    db_path: str | Path,
    *,
    scene: bool = False,
    scenario: str | None = None,
    host: str = "127.0.0.1",
    workers: int | None = None,
    cluster: str | None = None,
    max_time_limit: float = DEFAULT_LIMITS["max_time_limit"],
    max_batch: int = DEFAULT_LIMITS["max_batch"],
    max_body: int = DEFAULT_LIMITS["max_body"],
    max_queued: int = DEFAULT_LIMITS["max_queued"],
    max_mesh: int = DEFAULT_LIMITS["max_mesh"],
    keep_days: float | None = DEFAULT_RETENTION["keep_days"],
    max_jobs: int | None = DEFAULT_RETENTION["max_jobs"],
    hosts: list[str] | None = None,
    keep_alive: float = KEEP_ALIVE_S,
) -> FastAPI:
    """The app. With ``scene=True`` it includes :mod:`server.scene`'s router and runs its
    ``scene_lifespan``; with ``scene=False`` nothing of viser is imported. ``hosts``: the
    ``Host`` names answered (default :func:`allowed_hosts` of ``host``); ``keep_days`` and
    ``max_jobs``: the job store's retention (None: keep). Plans run on
    the Dask scheduler at ``cluster``, else on an embedded cluster of ``workers``
    processes; the live scene plans there too, through a Dask actor."""
    scene_mod = None
    if scene:
        try:
            from server import scene as scene_mod
        except ImportError as exc:
            raise SceneUnavailableError(
                f"the live 3D scene is not available ({exc}); "
                "run `prepush serve --no-scene` for the API alone"
            ) from exc

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        store = JobStore(db_path)
        jobs = JobManager(
            store,
            workers=workers,
            cluster=cluster,
            max_queued=max_queued,
            scene=scene_mod is not None,
        )
        await jobs.start()
        app.state.jobs = jobs
        retention = asyncio.create_task(_retain(app), name="prepush-retention")
        app.state.loop_lag = LoopLag()
        probe = asyncio.create_task(app.state.loop_lag.run(), name="prepush-loop-lag")
        if jobs.recovered["interrupted"] or jobs.recovered["requeued"]:
            log.warning(
                "job store %s: %d interrupted job(s) marked, %d queued job(s) re-queued",
                db_path,
                jobs.recovered["interrupted"],
                jobs.recovered["requeued"],
            )
        try:
            if scene_mod is not None:
                # Loopback only: browsers reach it through the API's /scene/ relay.
                async with scene_mod.scene_lifespan(app, host="127.0.0.1", scenario=scenario):
                    yield
            else:
                yield
        finally:
            for task in (retention, probe):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            app.state.streams.close_all()
            await jobs.stop()
            store.close()

    # Swagger UI and ReDoc from the fastapi-offline package: /docs works without a network.
    app = FastAPIOffline(
        title="prepush",
        summary="Stable prehensile pushing: check pushes and plan in-hand regrasps.",
        description=(
            "Plans of in-hand pushes for a parallel-jaw gripper (Chavan-Dafle & Rodriguez, "
            "ICRA 2018). SI units everywhere: metres, radians, newtons, seconds. Poses are "
            "(x, z, theta) of the object in the gripper frame. Errors name the field and "
            "the reason."
        ),
        version=_version(),
        lifespan=lifespan,
        # One schema per model: request bodies (added below) and responses share names.
        separate_input_output_schemas=False,
    )
    _document_bodies(app)
    app.state.limits = {
        "max_time_limit": float(max_time_limit),
        "max_batch": int(max_batch),
        "max_body": int(max_body),
        "max_queued": int(max_queued),
        "max_mesh": int(max_mesh),
    }
    app.state.retention = {"keep_days": keep_days, "max_jobs": max_jobs}
    app.state.streams = EventStreams(keep_alive=keep_alive)
    app.state.db_path = str(db_path)
    app.state.mesh_slots = asyncio.Semaphore(2)
    _install_error_handlers(app)
    app.add_middleware(
        BodyLimitMiddleware,
        limit=int(max_body),
        path_limits={MESH_ROUTE: int(max_mesh) + MULTIPART_OVERHEAD},
    )
    app.add_middleware(HostAllowListMiddleware, hosts=hosts or allowed_hosts(host))
    app.include_router(_api_router())
    app.include_router(batches_router)
    if scene_mod is not None:
        app.include_router(scene_mod.router)
    if (WEB_DIR / "index.html").exists():
        from fastapi.staticfiles import StaticFiles

        app.mount("/", StaticFiles(directory=WEB_DIR, html=True), name="web")
    else:

        @app.get("/", include_in_schema=False)
        async def index() -> HTMLResponse:
            return HTMLResponse(_FALLBACK_INDEX)

    return app


RETENTION_INTERVAL_S = 60.0


async def _retain(app: FastAPI) -> None:
    """Apply the retention policy now and every minute (in a thread: deleting is I/O)."""
    settings = app.state.retention
    while True:
        try:
            if settings["keep_days"] is not None or settings["max_jobs"] is not None:
                n = await asyncio.to_thread(
                    app.state.jobs.store.purge,
                    keep_days=settings["keep_days"],
                    max_jobs=settings["max_jobs"],
                )
                if n:
                    log.info("job store: %d finished job(s) past the retention policy deleted", n)
            app.state.streams._expire()
        except Exception:
            log.exception("retention")
        await asyncio.sleep(RETENTION_INTERVAL_S)


def _document_bodies(app: FastAPI) -> None:
    """The request bodies that :func:`~server.validation.validated` reads, in the OpenAPI
    document (FastAPI only knows the models it validates itself)."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = add_body_schemas(
                build(), [CheckRequest, PlanRequest, BatchRequest]
            )
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _version() -> str:
    try:
        return metadata.version("prepush")
    except metadata.PackageNotFoundError:
        return "0"


_FALLBACK_INDEX = """<!doctype html>
<html><head><meta charset="utf-8"><title>prepush</title></head>
<body style="font-family: sans-serif; max-width: 40em; margin: 2em auto">
<h1>prepush</h1>
<p>Stable prehensile pushing: the REST API is under <code>/api</code>.</p>
<ul>
<li><a href="/docs">API documentation</a> (<a href="/openapi.json">OpenAPI</a>)</li>
<li><a href="/api/health">/api/health</a></li>
<li><a href="/api/scenarios">/api/scenarios</a></li>
</ul>
</body></html>
"""
