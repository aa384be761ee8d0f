"""Where the repository keeps what ships with it (torch-free, so the service settings can read it)."""

from __future__ import annotations

from pathlib import Path
from typing import Final

__all__ = ["DEFAULT_STORE", "REPO_ROOT"]

REPO_ROOT: Final[Path] = Path(__file__).resolve().parents[1]
# the shipped model store: what `mtpgo serve` reads and `mtpgo reproduce` writes by default
DEFAULT_STORE: Final[Path] = REPO_ROOT / "models" / "store"
