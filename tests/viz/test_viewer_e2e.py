"""End to end: a real uvicorn server with real tiny checkpoints, the page in headless Chromium.

Debian's ``chromium`` (``/usr/bin/chromium``) is driven by Playwright's Python package with its own
driver (never ``playwright install``). The test loads an example scene, predicts with two models, checks
the drawn SVG elements against the scene and the responses, moves the time slider, pastes a scene, and
saves a screenshot to ``artifacts/viewer-e2e.png``. Every request the page makes must go to the service.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from _store import running_server, write_store
from _viz_scenes import load_example as load_example_file
from PIL import Image
from playwright.sync_api import BrowserContext, Page

from mtpgo.service.app import create_app
from mtpgo.service.routes.viewer import EXAMPLES_DIR
from mtpgo.service.settings import Settings
from mtpgo.service.wire_examples import EXAMPLE_HIGHWAY_SCENE
from mtpgo.viz.cli import register
from mtpgo.viz.inference import predict_with_models
from mtpgo.viz.scenefile import scene_metrics, scene_view
from mtpgo.viz.screenshot import (
    CHROMIUM,
    capture,
    chromium_context,
    load_example,
    open_viewer,
    predict_in_page,
)

torch.set_num_threads(1)

MODELS = ("round/2xi-heun", "round/st-rk4", "highd/2xi-rk4")
COMPONENTS = 3  # tests/_store.py TINY
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"

# CI installs chromium and sets MTPGO_REQUIRE_CHROMIUM=1, so there a missing browser fails, never skips.
pytestmark = pytest.mark.skipif(
    not CHROMIUM.is_file() and os.environ.get("MTPGO_REQUIRE_CHROMIUM") != "1",
    reason=f"{CHROMIUM} missing: install Debian's chromium (apt-get install -y chromium)",
)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("store")
    write_store(root, MODELS)
    return root


@pytest.fixture(scope="module")
def server(store: Path) -> Iterator[str]:
    with running_server(create_app(Settings(model_store=store, backend="torch"))) as url:
        yield url


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    with chromium_context(tmp_path_factory.mktemp("chromium-profile")) as context:  # a fresh profile
        yield context


@pytest.fixture
def page(browser: BrowserContext, server: str) -> Iterator[tuple[Page, list[str]]]:
    requests: list[str] = []
    errors: list[str] = []

    def on_request(r: Any) -> None:
        requests.append(r.url)

    def on_error(e: Any) -> None:
        errors.append(str(e.error))

    browser.on("request", on_request)
    browser.on("weberror", on_error)
    page = open_viewer(browser, server)
    yield page, requests
    page.close()
    browser.remove_listener("request", on_request)
    browser.remove_listener("weberror", on_error)
    assert not errors, f"JavaScript errors: {errors}"


# screen-y change per metre of world y in the first panel (the world group's transform)
Y_DIRECTION = "document.querySelector('.panel g.world').getCTM().d"


def _inside(page: Page) -> bool:
    """Whether every drawn history lies within its panel's SVG on screen (the view was fitted)."""
    return bool(
        page.evaluate(
            """() => [...document.querySelectorAll('.panel')].every(panel => {
                const box = panel.querySelector('svg').getBoundingClientRect();
                return [...panel.querySelectorAll('path.history')].every(p => {
                    const r = p.getBoundingClientRect();
                    return r.left >= box.left - 1 && r.right <= box.right + 1
                        && r.top >= box.top - 1 && r.bottom <= box.bottom + 1;
                });
            })"""
        )
    )


def _count(panel: Any, selector: str) -> int:
    return int(panel.eval_on_selector_all(selector, "els => els.length"))


def test_two_models_side_by_side_on_an_example(page: tuple[Page, list[str]], server: str) -> None:
    page_, requests = page
    options = page_.eval_on_selector_all("#example option", "os => os.map(o => o.value).filter(Boolean)")
    assert sorted(options) == ["highway", "roundabout"]
    load_example(page_, "roundabout")
    assert "roundabout" in (page_.text_content("#scene-info") or "")
    enabled = page_.eval_on_selector_all("#models input:not([disabled])", "xs => xs.map(x => x.value)")
    assert sorted(enabled) == ["round/2xi-heun", "round/st-rk4"]  # the highway model does not fit

    predict_in_page(page_, ("round/2xi-heun", "round/st-rk4"))
    assert page_.get_attribute("body", "data-predicted") == "2", page_.text_content("#status")
    doc = load_example_file("roundabout")
    view = scene_view(doc)
    n = len(view.agents)
    expected = predict_with_models(doc, ["round/2xi-heun", "round/st-rk4"], server=server)
    panels = page_.query_selector_all(".panel")
    assert [p.get_attribute("data-model") for p in panels] == ["round/2xi-heun", "round/st-rk4"]
    for panel, response in zip(panels, expected, strict=True):
        assert _count(panel, "path.history") == n and _count(panel, "path.box") == n
        assert _count(panel, "path.truth") == n and _count(panel, "image.background") == 1
        assert _count(panel, "path.mean") == n * COMPONENTS
        assert _count(panel, "ellipse.cov") == n * COMPONENTS  # at the slider's step (5 s)
        sizes = panel.eval_on_selector_all(
            "path.mean", "ps => ps.map(p => p.getBBox().width + p.getBBox().height)"
        )
        assert all(s > 0 for s in sizes)  # drawn, not empty
        # the page's ADE/FDE agree with the library's on the same (deterministic) answer
        metrics = scene_metrics(view, response["scenes"][0])
        stats = panel.query_selector(".stats")
        assert stats is not None
        assert float(stats.get_attribute("data-ade") or "nan") == pytest.approx(metrics["ade"], rel=1e-9)
        assert float(stats.get_attribute("data-fde") or "nan") == pytest.approx(metrics["fde"], rel=1e-9)
        text = stats.inner_text()
        assert "ADE / FDE" in text and f"{metrics['ade']:.2f} m" in text
        assert "inference" in text and "Server-Timing" in text and "round trip" in text

    # the time slider: paths up to 1 s (5 steps), ellipses at that step
    page_.eval_on_selector("#time", "e => { e.value = '5'; e.dispatchEvent(new Event('input')); }")
    assert page_.text_content("#time-label") == "t0 + 1.0 s"
    first = page_.query_selector_all(".panel")[0]
    points = first.eval_on_selector_all(
        "path.mean", "ps => ps.map(p => p.getAttribute('d').split('L').length)"
    )
    assert points == [5] * (n * COMPONENTS) and _count(first, "ellipse.cov") == n * COMPONENTS

    ARTIFACTS.mkdir(exist_ok=True)
    page_.eval_on_selector("#time", "e => { e.value = '25'; e.dispatchEvent(new Event('input')); }")
    page_.screenshot(path=str(ARTIFACTS / "viewer-e2e.png"), full_page=True)
    load_example(page_, "highway")  # another road: the round ticks go, the highway default is ticked
    checked = page_.eval_on_selector_all("#models input:checked", "xs => xs.map(x => x.value)")
    assert checked == ["highd/2xi-rk4"]
    assert all(u.startswith(server) for u in requests), [u for u in requests if not u.startswith(server)]
    posted = [u for u in requests if u.endswith("/predict")]
    assert len(posted) == 2


def test_pasted_scene_and_errors(page: tuple[Page, list[str]], server: str) -> None:
    page_, requests = page
    doc = load_example_file("highway")
    del doc["scenes"][0]["viewer"]  # a plain /predict body: no ground truth, no background
    page_.fill("#scene-json", json.dumps(doc))
    page_.click("#use-json")
    page_.wait_for_function("document.querySelector('#scene-info').textContent.includes('no ground truth')")
    predict_in_page(page_, ("highd/2xi-rk4",))
    assert page_.get_attribute("body", "data-predicted") == "1"
    panel = page_.query_selector(".panel")
    assert panel is not None and _count(panel, "path.mean") == len(doc["scenes"][0]["agents"]) * COMPONENTS
    assert _count(panel, "path.truth") == 0 and _count(panel, "path.marking") == 4
    assert "ADE" not in panel.inner_text()

    # a y-down (image-frame) scene without ground truth: drawn unflipped, fitted into the panel
    page_.fill("#scene-json", json.dumps(EXAMPLE_HIGHWAY_SCENE))
    page_.click("#use-json")
    predict_in_page(page_, ("highd/2xi-rk4",))
    assert page_.get_attribute("body", "data-predicted") == "1", page_.text_content("#status")
    assert (
        _inside(page_)
        and _count(page_, ".panel path.mean") == len(EXAMPLE_HIGHWAY_SCENE["agents"]) * COMPONENTS
    )
    downward = page_.evaluate(Y_DIRECTION)
    assert downward > 0  # world y grows down the screen in a y-down frame...

    page_.set_input_files("#upload", str(EXAMPLES_DIR / "roundabout.json"))  # an uploaded file
    page_.wait_for_function("document.querySelector('#scene-info').textContent.startsWith('roundabout')")
    panel = page_.query_selector(".panel")
    assert panel is not None and _count(panel, "path.truth") == len(
        load_example_file("roundabout")["scenes"][0]["agents"]
    )
    assert _count(panel, "circle.ring") == 1 and _count(panel, "image.background") == 0  # no image URL known
    assert _inside(page_) and page_.evaluate(Y_DIRECTION) < 0  # ... and up the screen in a y-up frame

    page_.fill("#scene-json", "{not json")
    page_.click("#use-json")
    page_.wait_for_selector("#status.error")
    doc["scenes"][0]["agents"][0]["history"][-1]["t"] = -1.0  # non-increasing time stamps: the service's 422
    page_.fill("#scene-json", json.dumps(doc))
    page_.click("#use-json")
    predict_in_page(page_, ("highd/2xi-rk4",))
    assert "HTTP 422" in (page_.text_content("#status") or "")
    assert all(u.startswith(server) for u in requests)


@pytest.mark.parametrize("where", ["server", "store"])
def test_cli_plots_two_models(
    where: str, server: str, store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scene = EXAMPLES_DIR / "roundabout.json"
    out = tmp_path / "fig.png"
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    target = ["--server", server] if where == "server" else ["--store", str(store)]
    args = parser.parse_args(
        [
            "plot",
            str(scene),
            "--model",
            "round/2xi-heun",
            "--model",
            "round/st-rk4",
            *target,
            "--out",
            str(out),
        ]
    )
    assert args.func(args) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(" ")[0] for line in lines[:2]] == ["round/2xi-heun", "round/st-rk4"]
    assert all("ADE" in line for line in lines[:2]) and lines[-1] == f"wrote {out}"


def test_screenshot_tool(browser: BrowserContext, server: str, tmp_path: Path) -> None:
    out = capture(server, tmp_path / "shot.png", example="highway", models=["highd/2xi-rk4"], context=browser)
    with Image.open(out) as png:
        assert png.width >= 1000 and png.height >= 600
    with pytest.raises(ValueError, match=r"\['round/st-rk4'\] are not loaded"):  # not for a highway scene
        capture(
            server,
            tmp_path / "bad.png",
            example="highway",
            models=["highd/2xi-rk4", "round/st-rk4"],
            context=browser,
        )
