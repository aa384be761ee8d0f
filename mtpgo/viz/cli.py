r"""``mtpgo plot``: draw a scene file with the predictions of one or more models to an image.

Example::

    mtpgo plot mtpgo/service/examples/roundabout.json --model round/2xi-heun --model round/st-rk4 \
        --server http://127.0.0.1:8000 --out fig.png
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from mtpgo.scene import DT, HORIZON_STEPS

__all__ = ["DEFAULT_SERVER", "register", "run_plot"]

log = logging.getLogger(__name__)
DEFAULT_SERVER = "http://127.0.0.1:8000"


def run_plot(args: argparse.Namespace) -> int:
    """Run ``mtpgo plot`` with parsed ``args``."""
    from mtpgo.viz.inference import predict_with_models
    from mtpgo.viz.plot import plot_scene, save_figure
    from mtpgo.viz.scenefile import scene_metrics, scene_view

    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request is noise here
    doc = json.loads(Path(args.scene).read_text())
    models = args.model or [None]
    options = {"components": args.components} if args.components else None
    responses = []
    if not args.no_predict:
        server = args.server or (None if args.store else DEFAULT_SERVER)
        responses = predict_with_models(
            doc, models, server=server, store=args.store, backend=args.backend, options=options
        )
    fig = plot_scene(
        doc,
        responses or None,
        scene_index=args.scene_index,
        base_dir=Path(args.scene).parent,
        horizon=args.horizon,
        n_std=args.n_std,
    )
    out = save_figure(fig, args.out, dpi=args.dpi)
    view = scene_view(doc, args.scene_index)
    for response in responses:
        entry = response["scenes"][args.scene_index]
        line = f"{entry['model']} ({entry['backend']}): inference {entry['timing']['inference_ms']:.1f} ms"
        if view.has_ground_truth:
            m = scene_metrics(view, entry)
            ade = "n/a" if m["ade"] is None else f"{m['ade']:.2f} m"
            fde = "n/a" if m["fde"] is None else f"{m['fde']:.2f} m"
            line += f", ADE {ade}, FDE {fde}"
        print(line)
    print(f"wrote {out}")
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``mtpgo plot`` to the top-level ``subparsers``."""
    p = subparsers.add_parser(
        "plot",
        help="draw a scene file with model predictions to an image",
        description="Post a scene file (the /predict format, optionally with viewer extras such as the "
        "ground-truth future) to the service once per model and draw road, histories, ground truth and "
        "each mixture component's mean path with covariance ellipses, one panel per model.",
    )
    p.add_argument("scene", help="scene file (.json), e.g. mtpgo/service/examples/roundabout.json")
    p.add_argument(
        "--model", action="append", help="model id, repeat to compare side by side (default: the road's)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--server", help=f"base URL of a running service (default {DEFAULT_SERVER})")
    where.add_argument("--store", help="model store to serve in-process instead of a server")
    where.add_argument("--no-predict", action="store_true", help="draw the scene alone")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch", help="runtime with --store")
    p.add_argument("--out", required=True, help="image to write (.png, .pdf, .svg)")
    p.add_argument("--scene-index", type=int, default=0, help="scene of a multi-scene file")
    p.add_argument("--components", type=int, help="draw only the k components of largest weight")
    p.add_argument(
        "--horizon", type=float, default=HORIZON_STEPS * DT, help="seconds of prediction drawn (<= 5)"
    )
    p.add_argument("--n-std", type=float, default=2.0, help="ellipse size in standard deviations")
    p.add_argument("--dpi", type=int, default=150)
    p.set_defaults(func=run_plot)
