"""The mtpgo prediction service (FastAPI): wire schemas, batching, ONNX Runtime / torch backends.

Entry points: :func:`create_app` (``uvicorn`` factory), :class:`Settings` (``MTPGO_*`` environment
variables) and the ``mtpgo serve`` command (:mod:`mtpgo.service.cli`). The wire format lives in
:mod:`mtpgo.service.schemas`.
"""

from mtpgo.service.app import create_app
from mtpgo.service.settings import Settings

__all__ = ["Settings", "create_app"]
