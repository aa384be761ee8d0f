"""``mtpgo serve``: run the prediction service with uvicorn.

The environment must be set before torch loads: ``OMP_WAIT_POLICY=PASSIVE`` (spinning OpenMP workers
made one scene up to 200x slower on a busy 2-core machine) and one intra-op thread per runner. For an
``mtpgo serve`` command line the ``mtpgo`` command imports only this module (and the lazy
:mod:`mtpgo.service` package), which sets them on import; if torch was loaded before that anyway (an
embedding program), ``serve`` re-executes itself with them.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["register", "serve"]

_SERVE_ENV = {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1"}


def _serving() -> bool:
    return "serve" in sys.argv[1:] and "OMP_WAIT_POLICY" not in os.environ


if _serving() and "torch" not in sys.modules:
    os.environ.update({k: v for k, v in _SERVE_ENV.items() if k not in os.environ})


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``serve`` subcommand."""
    parser = subparsers.add_parser(
        "serve",
        help="run the prediction service",
        description="Serve every checkpoint of the model store over HTTP (settings: MTPGO_* variables).",
    )
    parser.add_argument("--host", default=os.environ.get("MTPGO_HOST", "127.0.0.1"), help="bind address")
    parser.add_argument(
        "--port", type=int, default=int(os.environ.get("MTPGO_PORT", "8000")), help="TCP port"
    )
    parser.add_argument(
        "--model-store", type=Path, default=None, help="checkpoint directory (MTPGO_MODEL_STORE)"
    )
    parser.add_argument(
        "--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"]
    )
    parser.set_defaults(func=serve)


def serve(args: argparse.Namespace) -> int:
    """Run uvicorn on :func:`mtpgo.service.create_app` until interrupted."""
    if _serving():  # torch (and OpenMP) loaded before this module: start again with the settings
        os.environ.update({k: v for k, v in _SERVE_ENV.items() if k not in os.environ})
        os.execv(sys.executable, [sys.executable, "-m", "mtpgo.cli", *sys.argv[1:]])
    import uvicorn

    from mtpgo.service import Settings, create_app
    from mtpgo.service.server import raise_open_file_limit, uvicorn_config

    overrides = {} if args.model_store is None else {"model_store": args.model_store}
    settings = Settings(**overrides)
    app = create_app(settings)
    # every connection the concurrency limit admits, plus the model files, logs and spare
    raise_open_file_limit(settings.limit_concurrency + settings.backlog + 256)
    config = uvicorn_config(
        app, settings, host=args.host, port=args.port, log_level=args.log_level, access_log=False
    )
    uvicorn.Server(config).run()
    return 0
