"""piezohybrid: hybrid digital control of piezoelectric actuators.

A digital twin of a piezo stack and a piezo tube with their electronics, the
digital charge amplifier and the literature's baselines as compiled step
functions, and the thesis's experiments re-run on the twin.

    >>> import piezohybrid as ph
    >>> twin = ph.Twin("nec-ae0505d44h40")
    >>> ref = ph.signals.sine(0.3, twin.sample_time, 10.0, 5e-6)
    >>> res = ph.simulate(twin, ph.drive.DCA(), ref, reference_kind="displacement")
"""
from . import drive, metrics, signals
from .engine.batch import simulate_batch
from .engine.result import BatchResult, Event, SimulationResult
from .engine.runner import simulate
from .errors import LimitError, PiezoTypeError, PiezoValueError
from .plant.twin import PlantConfig, Twin
from .presets import list_presets, load_preset

__version__ = "0.1.0"
__all__ = ["Twin", "PlantConfig", "simulate", "simulate_batch", "signals", "drive", "metrics", "SimulationResult",
           "BatchResult", "Event",
           "load_preset", "list_presets", "PiezoValueError", "PiezoTypeError", "LimitError", "__version__"]
