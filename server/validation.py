"""Request bodies: validated off the event loop, with a time bound, into one error shape.

FastAPI validates a declared body on the event loop, so a body that is slow to validate (a
large scenario) stalls every other request, ``/api/health`` included. The POST routes
instead read the raw bytes and hand them to :func:`validated`, which checks the media type
(415), decodes and parses them (400 when not UTF-8 or not JSON), validates the pydantic
model and runs the route's own preparation (resolving the scenario, applying overrides,
building the mechanics) in a worker thread, bounded in time and in how many run at once.
Every refusal is an :class:`~server.models.InputError`: ``{"error", "detail": [{"field",
"reason"}]}``. The OpenAPI document still shows the models (:func:`json_body`,
:func:`add_body_schemas`).
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import Request
from pydantic import BaseModel, ValidationError
from pydantic.json_schema import models_json_schema

from server.models import InputError

T = TypeVar("T")

VALIDATION_TIMEOUT = 10.0
"""s: the longest a request's validation may take before it is refused (with the caps of
DESIGN.md §6 a full-size batch takes well under a second)."""
VALIDATION_SLOTS = 4
"""Validations running at once; more wait their turn (on the loop, without blocking it)."""

_slots: dict[int, asyncio.Semaphore] = {}

_TAGS = {"name", "inline"}
_PREFIXED = re.compile(r"^([A-Za-z_]\w*(?:\.\w+)*): (.+)$", re.S)


def field_of(loc: tuple | list) -> str:
    """Dotted field path of a pydantic error location (without 'body' and union tags)."""
    parts = [str(p) for p in loc]
    if parts and parts[0] == "body":
        parts = parts[1:]
    out: list[str] = []
    for i, p in enumerate(parts):
        # The scenario union's branch tags ('name' / 'inline') are not fields.
        if p in _TAGS and i > 0 and parts[i - 1] == "scenario":
            continue
        if p.startswith("function-") or p.startswith("tagged-union"):
            continue
        out.append(p)
    return ".".join(out) or "body"


def field_errors(errors: list[dict[str, Any]]) -> list[tuple[str | None, str]]:
    """(field, reason) pairs of pydantic errors (``ValidationError.errors()``)."""
    out: list[tuple[str | None, str]] = []
    for err in errors:
        field = field_of(err.get("loc", ()))
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        if err.get("type") == "missing" and field == "body":
            msg = "a JSON body is required"
        else:
            m = _PREFIXED.match(msg)
            if m and err.get("type") == "value_error":
                # Model-level checks say which field they mean: "pushers.0.segment: ..."
                field = f"{field}.{m.group(1)}" if field != "body" else m.group(1)
                msg = m.group(2)
        out.append((field, msg))
    return out


def parse_json(model: type[BaseModel], body: bytes) -> Any:
    """The validated model of a JSON body; raises :class:`InputError` (400 or 422)."""
    if not body.strip():
        raise InputError([("body", "a JSON body is required")], status=400, kind="malformed body")
    try:
        body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            [("body", f"the body is not UTF-8 text (bad byte at offset {exc.start})")],
            status=400,
            kind="malformed body",
        ) from None
    try:
        return model.model_validate_json(body)
    except ValidationError as exc:
        errors = exc.errors()
        bad_json = [e for e in errors if e.get("type") == "json_invalid"]
        if bad_json:
            why = (bad_json[0].get("ctx") or {}).get("error", bad_json[0].get("msg"))
            raise InputError(
                [("body", f"the body is not valid JSON ({why})")],
                status=400,
                kind="malformed body",
            ) from None
        raise InputError(field_errors(errors)) from None


def _media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


async def validated(
    request: Request,
    model: type[BaseModel],
    then: Callable[[Any], T] | None = None,
    *,
    timeout: float = VALIDATION_TIMEOUT,
) -> T:
    """``then(model instance)`` (or the instance) from the request's JSON body, computed in
    a worker thread within ``timeout`` seconds; raises :class:`InputError`."""
    media = _media_type(request)
    if media != "application/json" and not media.endswith("+json"):
        shown = media[:64] or "none"
        raise InputError(
            [("header.content-type", f"the body must be application/json (got {shown})")],
            status=415,
            kind="unsupported media type",
        )
    body = await request.body()

    def work() -> Any:
        value = parse_json(model, body)
        return then(value) if then is not None else value

    loop = asyncio.get_running_loop()
    slots = _slots.setdefault(id(loop), asyncio.Semaphore(VALIDATION_SLOTS))
    async with slots:
        try:
            return await asyncio.wait_for(asyncio.to_thread(work), timeout)
        except TimeoutError:
            raise InputError(
                [
                    (
                        "body",
                        f"validating this request took longer than {timeout:g} s; "
                        "send a smaller scenario or batch",
                    )
                ]
            ) from None


def json_body(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` of a route whose body :func:`validated` reads."""
    ref = {"$ref": f"#/components/schemas/{model.__name__}"}
    return {"requestBody": {"required": True, "content": {"application/json": {"schema": ref}}}}


def add_body_schemas(document: dict[str, Any], models: list[type[BaseModel]]) -> dict[str, Any]:
    """The OpenAPI document with the JSON schemas of ``models`` (and what they use)."""
    _, top = models_json_schema(
        [(m, "validation") for m in models], ref_template="#/components/schemas/{model}"
    )
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    for name, schema in top.get("$defs", {}).items():
        schemas.setdefault(name, schema)
    return document
