"""The mtpgo prediction service (FastAPI): wire schemas, batching, ONNX Runtime / torch backends.

Entry points: :func:`create_app` (``uvicorn`` factory), :class:`Settings` (``MTPGO_*`` environment
variables) and the ``mtpgo serve`` command (:mod:`mtpgo.service.cli`). The wire format lives in
:mod:`mtpgo.service.schemas`.

The two exports load lazily, so that importing :mod:`mtpgo.service.cli` does not pull in torch before
``mtpgo serve`` has set the threading environment.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mtpgo.service.app import create_app
    from mtpgo.service.settings import Settings

__all__ = ["Settings", "create_app"]

_EXPORTS = {"create_app": "mtpgo.service.app", "Settings": "mtpgo.service.settings"}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
