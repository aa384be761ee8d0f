"""The viewer's routes (page, static files, examples) and the page's self-containment (no external URLs)."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from html.parser import HTMLParser

import pytest
from _viz_scenes import EXAMPLES
from fastapi import FastAPI
from fastapi.testclient import TestClient
from typing_extensions import override

from mtpgo.service.errors import install_error_handlers
from mtpgo.service.routes import viewer
from mtpgo.service.routes.viewer import EXAMPLES_DIR, STATIC_DIR

# XML namespace names are identifiers, never fetched; nothing else absolute may appear in the page
NAMESPACES = {"http://www.w3.org/2000/svg"}
URL = re.compile(r"""(?:[a-z][a-z0-9+.-]*:)?//[^\s"'`)<>]+""", re.IGNORECASE)
STATIC_FILES = sorted(p.name for p in STATIC_DIR.iterdir() if p.is_file())


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(viewer.router)
    with TestClient(app) as c:
        yield c


def test_page_and_every_static_file_are_served(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert 'src="static/app.js"' in page.text
    types = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}
    for name in STATIC_FILES:
        r = client.get(f"/static/{name}")
        assert r.status_code == 200, name
        assert r.headers["content-type"].startswith(types[name[name.rindex(".") :]])
        assert r.content == (STATIC_DIR / name).read_bytes()


@pytest.mark.parametrize(
    "path", ["/static/nope.js", "/static/..%2Fschemas.py", "/examples/nope", "/examples/files/x.png"]
)
def test_unknown_names_are_404_with_the_error_shape(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.status_code == 404
    assert r.json()["code"] == "not_found"


def test_examples_are_listed_and_served(client: TestClient) -> None:
    listing = client.get("/examples").json()["examples"]
    assert [e["name"] for e in listing] == EXAMPLES
    assert {e["road"] for e in listing} == {"highway", "roundabout"}
    for entry in listing:
        assert entry["ground_truth"] and entry["agents"] >= 2
        doc = client.get(f"/examples/{entry['name']}").json()
        assert doc == json.loads((EXAMPLES_DIR / f"{entry['name']}.json").read_text())
        image = doc["scenes"][0]["viewer"]["background"]["image"]
        r = client.get(f"/examples/files/{image}")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.content[:4] == b"\x89PNG"


@pytest.mark.parametrize("name", STATIC_FILES)
def test_page_references_no_external_urls(name: str) -> None:
    text = (STATIC_DIR / name).read_text()
    found = set(URL.findall(text)) - NAMESPACES
    assert not found, f"{name} references {sorted(found)}: the page must work with the service alone"
    assert "@import" not in text and "cdn" not in text.lower()


class _Refs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[str] = []

    @override
    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]


def test_page_references_resolve_to_bundled_files_or_service_routes() -> None:
    parser = _Refs()
    parser.feed((STATIC_DIR / "index.html").read_text())
    routes = {"docs", "models"}
    for ref in parser.refs:
        assert not ref.startswith("/"), f"{ref}: relative URLs keep the page working under a path prefix"
        if ref.startswith("static/"):
            assert (STATIC_DIR / ref.removeprefix("static/")).is_file(), ref
        else:
            assert ref in routes, ref
    imports = re.findall(
        r"""from\s+["']([^"']+)["']""", "".join(p.read_text() for p in STATIC_DIR.glob("*.js"))
    )
    assert imports and all((STATIC_DIR / i.removeprefix("./")).is_file() for i in imports)
