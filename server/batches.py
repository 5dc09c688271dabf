"""Batches as sweeps: their table, their maps (JSON and PNG) and the ``/batches/{id}`` page.

The table is :func:`server.sweep.batch_table` (the rows ``prepush sweep`` writes), the maps
:func:`server.sweep.maps` / :func:`server.sweep.plot_maps` (the figure ``prepush sweep
--plot`` draws), computed from the job store while the batch runs, so the page that polls
them is live.
"""

from __future__ import annotations

import asyncio
import collections
import threading
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, JSONResponse, Response

from server import sweep
from server.models import ErrorResponse, InputError
from server.web_pages import WEB_DIR

_BATCH_ID = Annotated[str, PathParam(min_length=1, max_length=64, description="Batch id.")]
_AXIS = Annotated[
    Literal["pusher_friction", "finger_friction", "grip_force", "goal", "seed"] | None,
    Query(description="An axis of the sweep (default: the first / second swept)."),
]

router = APIRouter(
    responses={
        404: {"model": ErrorResponse, "description": "No such batch."},
        422: {"model": ErrorResponse, "description": "Invalid input: the fields and reasons."},
    }
)

_PNG_CACHE: collections.OrderedDict[tuple, bytes] = collections.OrderedDict()
_PNG_LOCK = threading.Lock()
_PNG_CACHE_SIZE = 32


def _table(request: Request, batch_id: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    batch = request.app.state.jobs.get_batch(batch_id)
    if batch is None:
        raise InputError(
            [("path.batch_id", f"no batch with id {batch_id!r}")], status=404, kind="not found"
        )
    return batch, sweep.batch_table(batch)


def _maps(rows, x: str | None, y: str | None) -> sweep.Maps:
    try:
        return sweep.maps(rows, x, y)
    except ValueError as exc:
        raise InputError([("query.x", str(exc))]) from None


@router.get("/api/batches", tags=["batches"])
async def list_batches(
    request: Request, limit: Annotated[int, Query(ge=1, le=200)] = 20
) -> dict[str, Any]:
    """The most recent batches first: size, plans finished and found."""
    return {"batches": request.app.state.jobs.store.list_batches(limit)}


@router.get(
    "/api/batches/{batch_id}/table",
    tags=["batches"],
    responses={200: {"content": {"text/csv": {}, "application/json": {}}}},
)
async def batch_table(
    batch_id: _BATCH_ID,
    request: Request,
    format: Annotated[Literal["csv", "json"], Query(description="csv or json")] = "csv",
) -> Response:
    """One row per plan: the swept values, seed, status and result (the columns of
    ``prepush sweep --out``)."""
    _, rows = _table(request, batch_id)
    if format == "json":
        return JSONResponse({"columns": list(sweep.TABLE_COLUMNS), "rows": rows})
    return Response(sweep.to_csv(rows), media_type="text/csv")


@router.get("/api/batches/{batch_id}/maps", tags=["batches"])
async def batch_maps(batch_id: _BATCH_ID, request: Request, x: _AXIS = None, y: _AXIS = None):
    """Success rate, median switch-overs and median planning time per cell of two axes."""
    batch, rows = _table(request, batch_id)
    m = _maps(rows, x, y)
    return {
        "batch": batch_id,
        "scenario": batch["scenario_name"],
        "axes": sweep.swept_axes(rows),
        "summary": sweep.summary(rows),
        **m.to_dict(),
    }


@router.get(
    "/api/batches/{batch_id}/maps.png",
    tags=["batches"],
    responses={200: {"content": {"image/png": {}}}},
    response_class=Response,
)
async def batch_maps_png(batch_id: _BATCH_ID, request: Request, x: _AXIS = None, y: _AXIS = None):
    """The maps as one PNG (the figure of ``prepush sweep --plot``)."""
    batch, rows = _table(request, batch_id)
    m = _maps(rows, x, y)
    key = (batch_id, m.x, m.y, tuple((r["status"], r["found"]) for r in rows))
    with _PNG_LOCK:
        png = _PNG_CACHE.get(key)
    if png is None:
        # Drawing takes a while: not on the event loop.
        png = await asyncio.to_thread(sweep.plot_maps, m, batch["scenario_name"])
        with _PNG_LOCK:
            _PNG_CACHE[key] = png
            while len(_PNG_CACHE) > _PNG_CACHE_SIZE:
                _PNG_CACHE.popitem(last=False)
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-cache"})


@router.get("/batches/{batch_id}", include_in_schema=False)
async def batch_page(batch_id: _BATCH_ID) -> FileResponse:
    return FileResponse(WEB_DIR / "batch.html", media_type="text/html")
