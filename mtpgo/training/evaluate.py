r"""Test-set evaluation and the process noise of the network-free baselines.

:func:`evaluate_model` streams the paper's metrics (:mod:`mtpgo.models.metrics`) over a split, for all
agents of all scenes (the paper's definition; an agent that appears in several scenes counts once per
scene) and for the scenes' target vehicles only.

The baselines need a process-noise covariance :math:`Q = \mathrm{diag}(\sigma_1^2, \sigma_2^2)` for
their NLL: it enters the velocity (CV, white-noise acceleration [m/s^2]), the acceleration (CA,
white-noise jerk [m/s^3]), or the turn rate and the speed (CTRV) or acceleration (CTRA) through the
EKF. :func:`fit_baseline_noise` fits it on the training split by minimising the ANLL of the first
``scenes`` training scenes over a log-spaced grid of :math:`(\sigma_1, \sigma_2)` (17 x 17 points over
1e-2 .. 1e2), refined once on a 9 x 9 grid spanning one grid cell either side of the best point.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Subset
from torch_geometric.data import Batch, Data

from mtpgo.collate import collate_batch
from mtpgo.data.dataset import make_loader, spread
from mtpgo.models.build import build_model
from mtpgo.models.config import ModelConfig
from mtpgo.models.losses import mixture_nll
from mtpgo.models.metrics import METRICS, MetricAccumulator
from mtpgo.models.predictor import MTPGO
from mtpgo.models.uncertainty import UncertaintyAccumulator, coverage_fraction, coverage_summary

__all__ = [
    "EVAL_BATCH_SIZE",
    "baseline_model",
    "evaluate_model",
    "fit_baseline_noise",
    "format_metrics",
    "full_evaluation",
]

log = logging.getLogger(__name__)

EVAL_BATCH_SIZE = 512  # the forward is bound by per-operator overhead, which larger batches amortise


@torch.no_grad()
def evaluate_model(
    model: MTPGO, dataset: Dataset[Data], batch_size: int = EVAL_BATCH_SIZE, uncertainty: bool = False
) -> dict[str, Any]:
    """The metrics of ``model`` on every scene of ``dataset``.

    The metrics are those of the calibrated prediction (:meth:`MTPGO.predict`, what users get); a model
    with a fitted calibration also reports its raw mixture's (``all_uncalibrated``: ADE, FDE and MR are
    the same, since calibration keeps the means and the top component).

    Args:
        model: any MTP-GO model (learned or baseline, which runs on a float64 copy); put in eval mode.
        dataset: scenes (e.g. :func:`mtpgo.data.cache.load_split` of ``"test"``).
        batch_size: scenes per forward pass (results agree across batch sizes to float rounding).
        uncertainty: also compute :mod:`mtpgo.models.uncertainty`'s metrics (all agents), of the
            calibrated and the raw mixture.

    Returns:
        ``{"all": {...}, "target": {...}}``, each :meth:`MetricAccumulator.compute` (``ade fde mr apde
        anll fnll agents final_agents``), plus ``all_uncalibrated`` when the calibration is fitted and
        ``uncertainty`` (``{"calibrated": ..., "uncalibrated": ...}``) when asked for.
    """
    model.eval()
    fitted = model.calibration.fitted
    # the baselines in float64: CTRV's and CTRA's first-step covariances are nearly singular, and in
    # float32 their NLL comes out wrong or NaN (see _NoiseBasis)
    double = not model.config.learnable
    if double:
        model = copy.deepcopy(model).double()
    every, target, raw = MetricAccumulator(), MetricAccumulator(), MetricAccumulator()
    share = coverage_fraction(len(dataset))  # type: ignore[arg-type]
    unc = {k: UncertaintyAccumulator(coverage_fraction=share) for k in ("calibrated", "uncalibrated")}
    for batch in make_loader(dataset, batch_size=batch_size, shuffle=False):
        if double:
            batch = _as_double(batch)
        raw_pred = model(batch)
        pred = model.calibrate(raw_pred)
        every.update_prediction(pred, batch)
        target.update_prediction(pred, batch, batch.is_target)
        if fitted:
            raw.update_prediction(raw_pred, batch)
        if uncertainty:
            y = batch.y[..., :2]
            unc["calibrated"].update(pred.pi, pred.mean, pred.cov, y, batch.fut_mask)
            if fitted:
                unc["uncalibrated"].update(raw_pred.pi, raw_pred.mean, raw_pred.cov, y, batch.fut_mask)
    out: dict[str, Any] = {"all": every.compute(), "target": target.compute()}
    if fitted:
        out["all_uncalibrated"] = raw.compute()
    if uncertainty:
        calibrated = unc["calibrated"].compute()
        out["uncertainty"] = {
            "calibrated": calibrated,
            "uncalibrated": unc["uncalibrated"].compute() if fitted else calibrated,
        }
    return out


def baseline_model(config: ModelConfig, sigma: tuple[float, float]) -> MTPGO:
    """A baseline model (``config.motion`` cv, ca, ctrv, ctra) with process-noise deviations ``sigma``."""
    return build_model(dataclasses.replace(config, baseline_noise=(float(sigma[0]), float(sigma[1]))))


def _as_double(batch: Batch) -> Batch:
    """A copy of ``batch`` with its floating-point tensors in float64."""
    out = batch.clone()
    for key in ("x", "y", "length", "width"):
        out[key] = batch[key].double()
    return out


class _NoiseBasis:
    r"""Position covariances of a baseline as an exact function of :math:`Q`.

    A baseline's mean rollout does not depend on :math:`Q` (there is no measurement update), so neither
    do the Jacobians :math:`F_k` along it (constant for CV and CA, state-dependent for CTRV and CTRA)
    and :math:`P_{k+1} = F_k P_k F_k^\top + G Q G^\top` is affine in :math:`Q`:

    .. math::
        P_k(\sigma) = P_k^{(0)} + \sigma_1^2 (P_k^{(1)} - P_k^{(0)}) + \sigma_2^2 (P_k^{(2)} - P_k^{(0)})

    with :math:`P^{(0)}` the rollout with :math:`Q = 0` and :math:`P^{(i)}` with :math:`Q = e_i e_i^\top`:
    three rollouts serve the whole grid search.
    """

    def __init__(self, model: MTPGO, batch: Batch) -> None:
        # float64 throughout: CTRV's and CTRA's first-step position covariances are nearly singular
        # (their lateral spread grows only through the turn-rate noise), and float32 rounding of them
        # moves the ANLL by several nats
        model, batch = model.double(), _as_double(batch)
        covs = []
        with torch.no_grad():
            for q in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)):
                model.baseline_q.copy_(torch.diag(torch.tensor(q)))
                pred = model(batch)
                covs.append(pred.cov)
        self.pi, self.mean, self.target = pred.pi, pred.mean, batch.y[..., :2]
        self.mask = batch.fut_mask
        self.base, self.d1, self.d2 = covs[0], covs[1] - covs[0], covs[2] - covs[0]

    def anll(self, sigma: tuple[float, float]) -> float:
        """ANLL as :class:`MetricAccumulator` computes it (per-agent mean over observed steps, then mean)."""
        cov = self.base + sigma[0] ** 2 * self.d1 + sigma[1] ** 2 * self.d2
        nll = mixture_nll(self.pi, self.mean, cov, self.target)  # (N, H)
        m = self.mask.to(nll.dtype)
        per_agent = torch.where(self.mask, nll, torch.zeros_like(nll)).sum(1) / m.sum(1).clamp_min(1.0)
        observed = self.mask.any(1)
        value = float(per_agent[observed].double().mean()) if bool(observed.any()) else math.inf
        return value if math.isfinite(value) else math.inf


def fit_baseline_noise(
    config: ModelConfig, train: Dataset[Data], scenes: int = 512
) -> tuple[tuple[float, float], dict[str, Any]]:
    r"""Fit the baseline's :math:`(\sigma_1, \sigma_2)` on training scenes (see the module docstring).

    Args:
        config: a baseline's config (``cv``, ``ca``, ``ctrv``, ``ctra``).
        train: the training split.
        scenes: how many of its scenes to use, spread evenly over the split (so over all its
            recordings or sites: the split is ordered by recording).

    Returns:
        The fitted sigmas and a record ``{"method", "scenes", "anll"}`` for the metadata.

    Raises:
        ValueError: ``config`` is a learned model, or ``train`` has no scenes.
    """
    if config.learnable:
        raise ValueError(f"fit_baseline_noise is for the baselines, not the learned {config.motion!r}")
    n = min(scenes, len(train))  # type: ignore[arg-type]
    if n == 0:
        raise ValueError(
            f"the training split has no scenes, so the process noise of {config.motion} cannot be fitted; "
            "fit it on a cache with training scenes (mtpgo evaluate --fit-data)"
        )
    picked = Subset(train, spread(len(train), n))  # type: ignore[arg-type]
    batch = collate_batch([picked[i] for i in range(n)])
    basis = _NoiseBasis(build_model(config).eval(), batch)
    best, best_val = (1.0, 1.0), math.inf
    grid = np.logspace(-2, 2, 17)
    step = float(np.log10(grid[1] / grid[0]))
    for s1 in grid:
        for s2 in grid:
            val = basis.anll((float(s1), float(s2)))
            if val < best_val:
                best, best_val = (float(s1), float(s2)), val
    centre = np.log10(best)
    for s1 in np.logspace(centre[0] - step, centre[0] + step, 9):
        for s2 in np.logspace(centre[1] - step, centre[1] + step, 9):
            val = basis.anll((float(s1), float(s2)))
            if val < best_val:
                best, best_val = (float(s1), float(s2)), val
    log.info("%s: fitted process noise sigma = (%.4g, %.4g), train ANLL %.3f", config.motion, *best, best_val)
    record = {
        "method": "grid search of the training ANLL (17x17 log grid 1e-2..1e2, refined 9x9), "
        "covariances exact in Q from three rollouts"
    }
    return best, record | {"scenes": n, "anll": best_val}


def full_evaluation(
    model: MTPGO,
    cache: Path,
    split: str = "test",
    batch_size: int = EVAL_BATCH_SIZE,
    timing_scenes: int = 100,
) -> dict[str, Any]:
    """Metrics (all agents and targets) and inference timing of ``model`` on a cached split.

    Returns:
        ``{"id", "split", "metrics", "metrics_target", "metrics_uncalibrated", "uncertainty",
        "calibration", "evaluation", "inference"}`` (``inference`` is ``None`` when ``timing_scenes`` is
        0), the layout of the store's metadata; ``metrics`` are the calibrated prediction's.
    """
    from mtpgo.data.cache import load_split  # the data package is only needed here
    from mtpgo.training.timing import inference_times

    data = load_split(cache, model.config.dataset, split, model.config.reads_context)
    metrics = evaluate_model(model, data, batch_size, uncertainty=True)
    timing = inference_times(model, data, timing_scenes) if timing_scenes > 0 else None
    unc = metrics["uncertainty"]
    tested = {"split": split, "before": coverage_summary(unc["uncalibrated"]),
              "after": coverage_summary(unc["calibrated"])}  # fmt: skip
    return {
        "id": model.config.model_id,
        "split": split,
        "metrics": metrics["all"],
        "metrics_target": metrics["target"],
        "metrics_uncalibrated": metrics.get("all_uncalibrated", metrics["all"]),
        "uncertainty": metrics["uncertainty"],
        "calibration": model.calibration.to_dict() | {"evaluated_on": tested},
        "evaluation": {"split": split, "batch_size": batch_size, "scenes": len(data), "cache": str(cache)},
        "inference": timing,
    }


def format_metrics(rows: dict[str, dict[str, float]]) -> str:
    """A plain-text table: one row per name, columns ADE FDE MR APDE ANLL FNLL and the agent count."""
    head = f"{'':<22}" + "".join(f"{m.upper():>9}" for m in METRICS) + f"{'agents':>9}"
    lines = [head]
    for name, m in rows.items():
        cells = "".join(f"{m.get(k, float('nan')):>9.3f}" for k in METRICS)
        lines.append(f"{name:<22}{cells}{int(m.get('agents', 0)):>9d}")
    return "\n".join(lines)
