"""agents: the paper's controller as the baseline, reference policies, training, comparison."""

from agents.policies import AdversarialPolicy, PaperController, RandomPolicy

__all__ = ["AdversarialPolicy", "PaperController", "RandomPolicy"]
