"""The report's figures (small PNGs under ``docs/img/``), drawn from the model store.

- ``training_progress.png`` (paper Fig. 4): validation ADE against training wall time, per solver, for
  ST, 2XI and NODE2 on rounD.
- ``inference_time.png`` (Fig. 5): inference time per forecast objective (one scene, batch 1, one
  thread) with its 95 % confidence interval, per model and solver.
- ``example_prediction.png`` (Fig. 3): one rounD test scene on the recording's background image (rounD
  convention: ``orthoPxToMeter * 10`` m per pixel, pixel ``(x, -y) / that``) with
  the target's history, ground truth and each stored rounD RK4 model's most likely mode, with 2-sigma
  covariance ellipses at 1, 3 and 5 s.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from matplotlib.patches import Ellipse
from PIL import Image

from mtpgo.collate import collate_batch
from mtpgo.models.build import load_checkpoint
from mtpgo.training.paper import TABLE3_MOTIONS, TABLE3_SOLVERS
from mtpgo.training.store import entry_context

__all__ = ["write_figures"]

log = logging.getLogger(__name__)
_DPI = 80
_ROUND_IMAGE_SCALE = 10.0  # rounD background images are the orthophoto down-scaled by 10


def _progress(entries: dict[str, dict[str, Any]], path: Path) -> bool:
    fig, axes = plt.subplots(1, len(TABLE3_MOTIONS), figsize=(10, 3.2), sharey=False)
    drawn = False
    for ax, motion in zip(axes, TABLE3_MOTIONS, strict=True):
        for solver in TABLE3_SOLVERS:
            hist = entries.get(f"round/{motion}-{solver}", {}).get("history") or []
            pts = [
                (h["wall_s"] / 60.0, h["val_ade"])
                for h in hist
                if h.get("wall_s") is not None and h.get("val_ade") is not None
            ]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker=".", label=solver)
                drawn = True
        ax.set_title(f"{motion.upper()} (rounD)")
        ax.set_xlabel("training wall time [min]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("validation ADE [m]")
    if drawn:
        axes[-1].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return drawn


def _inference(entries: dict[str, dict[str, Any]], path: Path) -> bool:
    rows = [
        (mid, e["inference"])
        for mid, e in sorted(entries.items())
        if e.get("inference") and e["dataset"] == "round"
    ]
    if not rows:
        return False
    fig, ax = plt.subplots(figsize=(10, 3.4))
    x = np.arange(len(rows))
    mean = np.array([r["mean_ms"] for _, r in rows])
    lo = mean - np.array([r["ci95_ms"][0] for _, r in rows])
    ax.bar(x, mean, yerr=lo, capsize=3, color="tab:blue", alpha=0.8)
    ax.set_xticks(x, [mid.split("/")[1] for mid, _ in rows], rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("ms per forecast objective")
    ax.set_title("Inference time, rounD test scenes (batch 1, 1 thread, 95% CI)")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return True


def _pick_scene(cache: Path) -> Any:
    from mtpgo.data.cache import load_split

    test = load_split(cache, "round", "test")
    best, best_turn = 0, -1.0
    for i in range(min(len(test), 400)):
        s = test[i]
        t = int(s.is_target.nonzero()[0, 0])
        if not bool(s.fut_mask[t].all()):
            continue
        psi = s.y[t, :, 6]
        turn = float(torch.atan2(torch.sin(psi[-1] - psi[0]), torch.cos(psi[-1] - psi[0])).abs())
        if 0.6 < turn < 2.0 and turn > best_turn:
            best, best_turn = i, turn
    return test[best]


def _example(entries: dict[str, dict[str, Any]], store: Path, root: Path, path: Path) -> bool:
    models = [
        mid
        for mid in sorted(entries)
        if mid.startswith("round/")
        and mid.endswith("-rk4")
        and entry_context(entries[mid]) in (None, "centre")
    ]
    if not models:
        return False
    scene = _pick_scene(Path(root) / "cache")
    rid = int(scene.recording_id[0])
    data = Path(root) / "raw" / "round" / "data"
    meta = pd.read_csv(data / f"{rid:02d}_recordingMeta.csv")
    mpp = float(meta["orthoPxToMeter"].iloc[0]) * _ROUND_IMAGE_SCALE
    origin = scene.origin[0].numpy()
    t = int(scene.is_target.nonzero()[0, 0])
    fig, ax = plt.subplots(figsize=(6, 6))
    img = np.asarray(Image.open(data / f"{rid:02d}_background.png").convert("RGB"))
    ax.imshow(img, extent=(0, img.shape[1] * mpp, -img.shape[0] * mpp, 0))  # world metres, y up
    hist = scene.x[t][scene.hist_mask[t], :2].numpy() + origin
    fut = scene.y[t, :, :2].numpy() + origin
    ax.plot(*hist.T, color="white", lw=2, label="history")
    ax.plot(*fut.T, color="black", lw=2, label="ground truth")
    batch = collate_batch([scene])
    for mid, colour in zip(models, [plt.get_cmap("tab10")(i) for i in range(10)], strict=False):
        model, _ = load_checkpoint(store / f"{mid}.pt")
        with torch.inference_mode():
            pred = model(batch)
        j = int(pred.pi[t].argmax())
        mean = pred.mean[t, j].numpy() + origin
        ax.plot(*mean.T, color=colour, lw=1.5, label=mid.split("/")[1])
        for k in (4, 14, 24):
            vals, vecs = np.linalg.eigh(pred.cov[t, j, k].double().numpy())
            angle = float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))
            w, h = 4.0 * np.sqrt(np.maximum(vals[::-1], 0.0))
            ax.add_patch(Ellipse(tuple(mean[k]), w, h, angle=angle, fill=False, color=colour, lw=1))
    pts = np.concatenate([hist, fut])
    centre, half = pts.mean(0), max(15.0, float(np.abs(pts - pts.mean(0)).max()) + 8.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_title(f"rounD test scene (recording {rid}): most likely mode, 2σ at 1/3/5 s")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return True


def write_figures(entries: dict[str, dict[str, Any]], store: Path, root: Path, img: Path) -> list[str]:
    """Draw every figure that the store allows; returns the file names written."""
    out = []
    figures: tuple[tuple[str, Callable[[Path], bool]], ...] = (
        ("training_progress.png", lambda p: _progress(entries, p)),
        ("inference_time.png", lambda p: _inference(entries, p)),
        ("example_prediction.png", lambda p: _example(entries, Path(store), Path(root), p)),
    )
    for name, draw in figures:
        try:
            if draw(img / name):
                out.append(name)
        except (OSError, KeyError, ValueError) as exc:  # a missing image or file must not stop the report
            log.warning("figure %s skipped: %s", name, exc)
    return out
