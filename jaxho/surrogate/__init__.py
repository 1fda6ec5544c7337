"""The learned warm-start generator: decoupled encoder-decoder LSTMs (docs/formulation.md §4).

Loading and predicting never import :mod:`jaxho.surrogate.train`: ``train``, ``loss_weights`` and
``p_tf`` are imported from it on first access (PEP 562).
"""

import importlib
import sys
import types

from .checkpoint import CheckpointError
from .model import SubNet
from .predict import DEFAULT_MODEL, Prediction, Surrogate, accuracy

_TRAINING = ("loss_weights", "p_tf", "train")

__all__ = ["DEFAULT_MODEL", "CheckpointError", "Prediction", "SubNet", "Surrogate", "accuracy", "loss_weights",
           "p_tf", "train"]


def __getattr__(name: str):
    if name in _TRAINING:
        return getattr(importlib.import_module(f"{__name__}.train"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *_TRAINING})


class _Package(types.ModuleType):
    """``jaxho.surrogate.train`` stays the function :func:`~jaxho.surrogate.train.train` when the import
    system binds the submodule of that name to its package (as an eager ``from .train import train`` left it)."""

    def __setattr__(self, name, value):
        if name == "train" and isinstance(value, types.ModuleType):
            value = value.train
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
