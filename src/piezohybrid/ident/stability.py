"""Free-run stability of NARX models, in three modules; this one gathers their names.

* :mod:`piezohybrid.ident.poles`: :func:`arx_poles`, the poles of an ARX model's output recursion;
* :mod:`piezohybrid.ident.domain`: :func:`regressor_box` and :class:`DomainClampedNarx`, the map's
  training domain and a model clamped to it;
* :mod:`piezohybrid.ident.refine`: :func:`refine_output_error`, output-error (simulation-error)
  refinement of a fitted map, with :func:`simulation_residuals` and :func:`refinable_indices`.
"""
from piezohybrid.ident.domain import DomainClampedNarx, regressor_box
from piezohybrid.ident.poles import arx_poles
from piezohybrid.ident.refine import (DEFAULT_HORIZONS, RefineResult, refinable_indices, refine_output_error,
                                      simulation_residuals)

__all__ = ["arx_poles", "regressor_box", "DomainClampedNarx", "DEFAULT_HORIZONS", "RefineResult",
           "refinable_indices", "refine_output_error", "simulation_residuals"]
