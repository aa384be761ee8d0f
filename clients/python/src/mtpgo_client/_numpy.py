"""Lazy access to numpy, the optional dependency of the array helpers (``mtpgo-client[numpy]``)."""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["numpy"]


def numpy() -> ModuleType:
    """Import numpy on first use.

    Raises:
        ImportError: numpy is not installed; the message names the extra that installs it.
    """
    try:
        return importlib.import_module("numpy")
    except ImportError as exc:
        raise ImportError(
            "the array helpers of mtpgo-client need numpy: pip install 'mtpgo-client[numpy]'"
        ) from exc
