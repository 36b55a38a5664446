"""Drives and estimators as per-sample step functions, and the thin classes that configure them.

Each drive is one module (its step, params layout and class); the lines below register the
built-in ones (a class with a ``step`` registers itself when it is created, see ``registry``).
"""
from . import layout
from .base import DRIVES, Drive
from .charge_amp import ChargeAmplifier, Comstock
from .dca import DCA
from .drift import LeakyDCA, LowPassBiasDCA, ResetDCA
from .drift_model import FusedDCA
from .feedforward import InversePIDrive
from .pid import PIDDrive
from .sensorless import SensorlessDrive
from .voltage import CapacitorInsertion, VoltageDrive

__all__ = ["Drive", "DRIVES", "layout", "VoltageDrive", "CapacitorInsertion", "DCA", "ChargeAmplifier",
           "Comstock", "PIDDrive", "InversePIDrive", "LowPassBiasDCA", "ResetDCA", "LeakyDCA", "FusedDCA",
           "SensorlessDrive"]
