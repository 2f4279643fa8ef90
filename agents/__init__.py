"""agents: the paper's controller as the baseline, reference policies, training, comparison.

The policies and the training entry points are imported lazily, so that
``agents.cli`` starts without loading the simulator (and can silence PyBullet's
start-up banner when it does) and without importing torch and stable-baselines3.

``train`` is both the submodule :mod:`agents.train` and its function
:func:`agents.train.train`; ``from agents import train`` gives the function as
long as the submodule was not imported first (then it gives the submodule), so
code inside the project imports ``from agents.train import train``.
"""

from __future__ import annotations

import importlib
from typing import Any

_POLICIES = ("AdversarialPolicy", "PaperController", "RandomPolicy")
_TRAINING = ("TrainResult", "load_policy", "train")

__all__ = [*_POLICIES, *_TRAINING]


def __getattr__(name: str) -> Any:
    if name in _POLICIES:
        from agents import policies

        return getattr(policies, name)
    if name in _TRAINING:
        value = getattr(importlib.import_module("agents.train"), name)
        globals()[name] = value  # importing agents.train bound the submodule to "train"
        return value
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
