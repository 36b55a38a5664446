"""Black-box identification: NARX regressors with extrema, subtractive clustering, Sugeno/ANFIS,
the semi-linear ANN, ARX, validation, the hybrid velocity method and model files."""
from .hybrid import HybridVelocity, fit_velocity_gain
from .modelfile import load_model, save_model
from .narx import NarxModel, SugenoEstimator
from .regressors import NarxSpec
from .validation import error_vs_horizon, validate

__all__ = ["NarxSpec", "NarxModel", "SugenoEstimator", "HybridVelocity", "fit_velocity_gain", "validate",
           "error_vs_horizon", "save_model", "load_model"]
