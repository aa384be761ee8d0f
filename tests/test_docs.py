"""Every relative link of the README and docs/ resolves: the file exists, and an anchor names a heading."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def _links(page: Path) -> list[str]:
    """The relative link targets of a markdown page, code blocks left out."""
    text = FENCE.sub("", page.read_text())
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+:", t)]


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    headings = re.findall(r"^#+ (.+)$", FENCE.sub("", page.read_text()), re.M)
    return {re.sub(r"[^\w\- ]", "", h).strip().lower().replace(" ", "-") for h in headings}


CASES = [(page, target) for page in PAGES for target in _links(page)]


def test_the_readme_fits_on_a_page_and_links_docs() -> None:
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200
    linked = {(ROOT / t.partition("#")[0]).resolve() for t in _links(ROOT / "README.md")}
    unlinked = [p.name for p in PAGES[1:] if p.resolve() not in linked]
    assert not unlinked, f"docs pages the README does not link: {unlinked}"


@pytest.mark.parametrize(("page", "target"), CASES, ids=[f"{p.relative_to(ROOT)}->{t}" for p, t in CASES])
def test_relative_link_resolves(page: Path, target: str) -> None:
    path, _, anchor = target.partition("#")
    file = (page.parent / path).resolve() if path else page
    assert file.exists(), f"{page.relative_to(ROOT)} links {target!r}, which does not exist"
    if anchor and file.suffix == ".md":
        assert anchor in _anchors(file), f"{page.relative_to(ROOT)} links {target!r}: no such heading"


def _fenced(page: Path, after: str, lang: str) -> str:
    """The first ``lang`` code block of ``page`` after the heading ``after``."""
    text = page.read_text()
    match = re.search(rf"^```{lang}\n(.*?)^```", text[text.index(after) :], re.M | re.S)
    assert match, f"no {lang} block after {after!r} in {page.name}"
    return match.group(1)


def test_readme_library_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    torch.set_num_threads(1)
    monkeypatch.chdir(tmp_path)  # it writes its checkpoint to the working directory
    exec(compile(_fenced(ROOT / "README.md", "## Library example", "python"), "README.md", "exec"), {})
    assert (tmp_path / "round-st-rk4.pt").is_file()


def test_readme_curl_example_is_the_openapi_example() -> None:
    from mtpgo.service.wire_examples import EXAMPLE_REQUEST

    command = _fenced(ROOT / "README.md", "## curl example", "bash")
    body = command[command.index("-d '") + 4 : command.rindex("'")]
    assert json.loads(body) == EXAMPLE_REQUEST
