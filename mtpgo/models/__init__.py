"""The model library: motion models, ODE solvers, the EKF time update, and the MTP-GO network on top."""

from __future__ import annotations

from mtpgo.models.build import CheckpointError, build_model, load_checkpoint, save_checkpoint
from mtpgo.models.config import ModelConfig
from mtpgo.models.ekf import process_noise, process_noise_term, reference_jacobian, time_update
from mtpgo.models.losses import LossSchedule, LossWeights, ewta_loss, mixture_nll, nll_loss, training_loss
from mtpgo.models.metrics import METRICS, MetricAccumulator, agent_metrics
from mtpgo.models.motion import LEARNED_MOTION_MODELS, MOTION_MODELS, MotionModel, build_motion_model
from mtpgo.models.predictor import MTPGO, Prediction
from mtpgo.models.solvers import SOLVERS, TABLEAUS, Solver, Tableau, get_solver, rk_step

__all__ = [
    "LEARNED_MOTION_MODELS",
    "METRICS",
    "MOTION_MODELS",
    "MTPGO",
    "SOLVERS",
    "TABLEAUS",
    "CheckpointError",
    "LossSchedule",
    "LossWeights",
    "MetricAccumulator",
    "ModelConfig",
    "MotionModel",
    "Prediction",
    "Solver",
    "Tableau",
    "agent_metrics",
    "build_model",
    "build_motion_model",
    "ewta_loss",
    "get_solver",
    "load_checkpoint",
    "mixture_nll",
    "nll_loss",
    "process_noise",
    "process_noise_term",
    "reference_jacobian",
    "rk_step",
    "save_checkpoint",
    "time_update",
    "training_loss",
]
