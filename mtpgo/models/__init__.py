"""The model library: motion models, ODE solvers and the EKF time update (and the network on top)."""

from __future__ import annotations

from mtpgo.models.ekf import process_noise, process_noise_term, reference_jacobian, time_update
from mtpgo.models.motion import LEARNED_MOTION_MODELS, MOTION_MODELS, MotionModel, build_motion_model
from mtpgo.models.solvers import SOLVERS, TABLEAUS, Solver, Tableau, get_solver, rk_step

__all__ = [
    "LEARNED_MOTION_MODELS",
    "MOTION_MODELS",
    "SOLVERS",
    "TABLEAUS",
    "MotionModel",
    "Solver",
    "Tableau",
    "build_motion_model",
    "get_solver",
    "process_noise",
    "process_noise_term",
    "reference_jacobian",
    "rk_step",
    "time_update",
]
