r"""Drive the viewer page in headless Chromium: open it, load an example, predict, take a screenshot.

Uses Debian's ``chromium`` (``/usr/bin/chromium``) through the Python ``playwright`` package (a dev
dependency; its bundled driver is used, ``playwright install`` is never needed). The screenshot
of docs/viewer.md is made with a running service::

    mtpgo serve --port 8000 &
    python -m mtpgo.viz.screenshot --server http://127.0.0.1:8000 --example roundabout \
        --model round/2xi-heun --model round/st-rk4 --out docs/img/viewer.png
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Final

if TYPE_CHECKING:
    from playwright.sync_api import BrowserContext, Page, ViewportSize

__all__ = [
    "CHROMIUM",
    "CHROMIUM_FLAGS",
    "capture",
    "chromium_context",
    "main",
    "open_viewer",
    "predict_in_page",
]

log = logging.getLogger(__name__)

CHROMIUM: Final[Path] = Path("/usr/bin/chromium")
CHROMIUM_FLAGS: Final[tuple[str, ...]] = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
)  # fmt: skip
VIEWPORT: Final[ViewportSize] = {"width": 1500, "height": 950}


@contextlib.contextmanager
def chromium_context(
    profile: str | Path | None = None, executable: str | Path = CHROMIUM
) -> Iterator[BrowserContext]:
    """A headless Chromium with a fresh user-data dir (``profile``, else a temporary one).

    Raises:
        FileNotFoundError: no Chromium at ``executable`` (``apt-get install -y chromium``).
    """
    from playwright.sync_api import sync_playwright

    if not Path(executable).is_file():
        raise FileNotFoundError(
            f"no Chromium at {executable}: install Debian's chromium (apt-get install -y chromium)"
        )
    with contextlib.ExitStack() as stack:
        if profile is None:
            profile = stack.enter_context(tempfile.TemporaryDirectory(prefix="mtpgo-chromium-"))
        p = stack.enter_context(sync_playwright())
        context = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(executable),
            headless=True,
            args=list(CHROMIUM_FLAGS),
            viewport=VIEWPORT,
        )
        stack.callback(context.close)
        yield context


def open_viewer(context: BrowserContext, server: str, timeout_ms: float = 20_000) -> Page:
    """A new page on the viewer at ``server``, once it has loaded the model and example lists."""
    page = context.new_page()
    page.goto(f"{server.rstrip('/')}/")
    page.wait_for_selector("body[data-ready=true]", timeout=timeout_ms)
    return page


def load_example(page: Page, name: str) -> None:
    """Choose a bundled example scene and wait until it is drawn."""
    loads = int(page.evaluate("Number(document.body.dataset.loads || 0)"))
    page.select_option("#example", name)
    page.wait_for_function(f"Number(document.body.dataset.loads || 0) > {loads}")


def predict_in_page(page: Page, models: Sequence[str], timeout_ms: float = 60_000) -> None:
    """Tick exactly ``models``, press Predict and wait for the answers.

    Raises:
        ValueError: a model is not loaded or does not fit the scene's road (the message lists those that do).
    """
    boxes = {
        box.get_attribute("value"): box for box in page.query_selector_all("#models input:not([disabled])")
    }
    missing = [m for m in models if m not in boxes]
    if missing:
        raise ValueError(
            f"models {missing} are not loaded for this scene's road; available: {sorted(map(str, boxes))}"
        )
    for value, box in boxes.items():
        box.set_checked(value in models)
    rounds = int(page.evaluate("Number(document.body.dataset.predictions || 0)"))
    page.click("#predict")
    page.wait_for_function(f"Number(document.body.dataset.predictions || 0) > {rounds}", timeout=timeout_ms)


def capture(
    server: str,
    out: str | Path,
    *,
    example: str = "roundabout",
    models: Sequence[str] = ("round/2xi-heun", "round/st-rk4"),
    executable: str | Path = CHROMIUM,
    context: BrowserContext | None = None,
) -> Path:
    """Screenshot the viewer with ``example`` predicted by ``models`` side by side.

    Args:
        server: base URL of the service.
        out: PNG to write (parent folders created).
        example: bundled example scene.
        models: model ids, one panel each.
        executable: Chromium to launch (when no ``context`` is given).
        context: an open browser context to use instead of launching one (Playwright's sync API runs
            one instance per thread).

    Raises:
        ValueError: a model is not loaded for the example's road.
        RuntimeError: a prediction failed (the page's status line is in the message).
    """
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        if context is None:
            context = stack.enter_context(chromium_context(executable=executable))
        page = open_viewer(context, server)
        stack.callback(page.close)
        load_example(page, example)
        predict_in_page(page, models)
        if page.get_attribute("body", "data-predicted") != str(len(models)):
            raise RuntimeError(f"prediction failed: {page.text_content('#status')}")
        page.screenshot(path=str(target), full_page=True)
    return target


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mtpgo.viz.screenshot``: screenshot the viewer of a running service."""
    parser = argparse.ArgumentParser(
        prog="python -m mtpgo.viz.screenshot", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--server", default="http://127.0.0.1:8000", help="base URL of a running service")
    parser.add_argument("--example", default="roundabout", help="bundled example scene")
    parser.add_argument(
        "--model", action="append", help="model id (repeat; default round/2xi-heun, round/st-rk4)"
    )
    parser.add_argument("--out", required=True, type=Path, help="PNG to write")
    parser.add_argument("--chromium", default=str(CHROMIUM), help="Chromium executable")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    models = args.model or ["round/2xi-heun", "round/st-rk4"]
    out = capture(args.server, args.out, example=args.example, models=models, executable=args.chromium)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
