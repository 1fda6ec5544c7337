"""The learned warm-start generator: decoupled encoder-decoder LSTMs (SPEC section 4)."""

from .checkpoint import CheckpointError
from .model import SubNet
from .predict import DEFAULT_MODEL, Prediction, Surrogate, accuracy
from .train import loss_weights, p_tf, train

__all__ = ["DEFAULT_MODEL", "CheckpointError", "Prediction", "SubNet", "Surrogate", "accuracy", "loss_weights",
           "p_tf", "train"]
