"""Training, evaluation, the paper's tables and the model store (``mtpgo train|evaluate|reproduce``)."""

from mtpgo.training.config import TrainConfig
from mtpgo.training.evaluate import evaluate_model, fit_baseline_noise, full_evaluation
from mtpgo.training.store import DEFAULT_STORE, read_entries, read_entry, write_entry
from mtpgo.training.trainer import TrainResult, train

__all__ = [
    "DEFAULT_STORE",
    "TrainConfig",
    "TrainResult",
    "evaluate_model",
    "fit_baseline_noise",
    "full_evaluation",
    "read_entries",
    "read_entry",
    "train",
    "write_entry",
]
