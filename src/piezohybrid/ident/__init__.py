"""Black-box identification: NARX regressors with extrema, subtractive clustering, Sugeno/ANFIS,
the semi-linear ANN, ARX, validation, the hybrid velocity method and model files.

One model type, :class:`NarxModel`, over three maps, each in its own module with its fit, its
compiled evaluation and its gradient (``arx``, ``semilinear``, ``sugeno`` with ``anfis``);
``kernel`` packs a fitted model into flat arrays and holds the one compiled NARX step (the
free-run ``step`` a drive calls); ``hybrid`` (ch4.3 eq 21) hooks into that step's regressor;
``refine`` (output-error refinement), ``domain`` (training box) and ``poles`` (ARX stability);
``operators`` the hysteresis operators fitted to data (Prandtl-Ishlinskii and its generalised form,
Preisach, Bouc-Wen), alone, through an ARX block (Hammerstein) or as a NARX regressor.
"""
from .hybrid import HybridVelocity, fit_velocity_gain
from .modelfile import load_model, save_model
from .narx import NarxModel, SugenoEstimator
from .operators import OperatorModel, fit_operator, fit_operator_model
from .regressors import NarxSpec
from .validation import error_vs_horizon, validate

__all__ = ["NarxSpec", "NarxModel", "SugenoEstimator", "HybridVelocity", "fit_velocity_gain", "validate",
           "error_vs_horizon", "save_model", "load_model", "OperatorModel", "fit_operator", "fit_operator_model"]
