"""Every thesis table and figure as an experiment on the twin (see ``base``)."""
from .base import REGISTRY, Experiment, ExperimentResult, experiment, get, ids

__all__ = ["REGISTRY", "Experiment", "ExperimentResult", "experiment", "get", "ids"]
