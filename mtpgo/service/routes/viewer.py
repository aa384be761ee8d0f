"""The scene viewer: the page at ``/``, its static files, and the bundled example scenes.

- ``GET /``: the viewer page (``mtpgo/service/static/index.html``; plain HTML, JS and CSS, no build step,
  nothing fetched from outside the service).
- ``GET /static/{name}``: the page's scripts and style sheet.
- ``GET /examples``: the bundled example scenes (``mtpgo/service/examples/*.json``).
- ``GET /examples/{name}``: one example, a ``/predict`` body whose scenes carry a ``viewer`` key with the
  ground-truth future (strip it before posting: the wire models reject unknown fields).
- ``GET /examples/files/{name}``: files the examples refer to (background images).

Names are looked up in the folder listings, never joined into paths, so no request reaches outside them.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Final

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, HTMLResponse
from pydantic import BaseModel, Field

from mtpgo.service.schemas import ErrorResponse

__all__ = ["EXAMPLES_DIR", "STATIC_DIR", "ExampleInfo", "ExampleList", "router"]

log = logging.getLogger(__name__)

_SERVICE_DIR: Final[Path] = Path(__file__).resolve().parents[1]
STATIC_DIR: Final[Path] = _SERVICE_DIR / "static"
EXAMPLES_DIR: Final[Path] = _SERVICE_DIR / "examples"
_STATIC_TYPES: Final[dict[str, str]] = {
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".html": "text/html; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
}
_IMAGE_TYPES: Final[dict[str, str]] = {".png": "image/png", ".jpg": "image/jpeg"}

router = APIRouter(tags=["viewer"])


class ExampleInfo(BaseModel):
    """One bundled example scene."""

    name: str = Field(description="Name to fetch it by: `GET /examples/{name}`.")
    title: str = Field(description="Human-readable title.")
    road: str = Field(description="Road type of its (first) scene: highway or roundabout.")
    agents: int = Field(description="Agents in its first scene.")
    ground_truth: bool = Field(description="Whether it carries the observed future (`viewer.ground_truth`).")


class ExampleList(BaseModel):
    """Body of ``GET /examples``."""

    examples: list[ExampleInfo] = Field(description="Bundled examples, sorted by name.")


def _not_found(what: str, name: str, available: Iterable[str]) -> HTTPException:
    """A 404 (the service's error handlers turn it into an ``ErrorResponse`` with code ``not_found``)."""
    return HTTPException(404, f"unknown {what} {name!r}; available: {', '.join(available) or 'none'}")


def _files(folder: Path, suffixes: dict[str, str]) -> dict[str, Path]:
    if not folder.is_dir():
        return {}
    return {p.name: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix in suffixes}


def _lookup(folder: Path, suffixes: dict[str, str], name: str, what: str) -> Path:
    files = _files(folder, suffixes)
    if name not in files:
        raise _not_found(what, name, files)
    return files[name]


def _examples() -> dict[str, Path]:
    return {p.stem: p for p in _files(EXAMPLES_DIR, {".json": ""}).values()}


def _info(name: str, path: Path) -> ExampleInfo:
    doc: dict[str, Any] = json.loads(path.read_text())
    scene = doc["scenes"][0] if "scenes" in doc else doc
    extra = scene.get("viewer", {})
    return ExampleInfo(
        name=name,
        title=str(extra.get("source", {}).get("title", name)),
        road=str(scene["road"]["type"]),
        agents=len(scene["agents"]),
        ground_truth=bool(extra.get("ground_truth")),
    )


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
async def page() -> HTMLResponse:
    """The viewer page."""
    return HTMLResponse((STATIC_DIR / "index.html").read_text(encoding="utf-8"))


@router.get("/static/{name}", include_in_schema=False)
async def static_file(name: str) -> FileResponse:
    """A script or style sheet of the page."""
    path = _lookup(STATIC_DIR, _STATIC_TYPES, name, "static file")
    return FileResponse(path, media_type=_STATIC_TYPES[path.suffix], headers={"Cache-Control": "no-cache"})


@router.get("/examples", response_model=ExampleList, summary="Bundled example scenes")
async def list_examples() -> ExampleList:
    """The example scenes shipped with the service (highway and roundabout, with ground truth)."""
    out = []
    for name, path in _examples().items():
        try:
            out.append(_info(name, path))
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            log.error("example %s is not a scene file: %s", path, exc)
    return ExampleList(examples=out)


@router.get("/examples/files/{name}", include_in_schema=False)
async def example_file(name: str) -> FileResponse:
    """A file an example refers to (its background image)."""
    path = _lookup(EXAMPLES_DIR, _IMAGE_TYPES, name, "example file")
    return FileResponse(path, media_type=_IMAGE_TYPES[path.suffix])


@router.get(
    "/examples/{name}",
    summary="One example scene",
    responses={
        200: {"description": "A `/predict` body; each scene's `viewer` key holds the ground truth."},
        404: {"model": ErrorResponse, "description": "No bundled example has this name."},
    },
)
async def get_example(name: str) -> FileResponse:
    """One example scene file, e.g. ``/examples/roundabout``: post it to ``/predict`` without ``viewer``."""
    examples = _examples()
    if name not in examples:
        raise _not_found("example", name, examples)
    return FileResponse(examples[name], media_type="application/json")
