"""Drives and estimators as per-sample step functions, and the thin classes that configure them."""
from .base import (DCA, CapacitorInsertion, ChargeAmplifier, Comstock, Drive, InversePIDrive, PIDDrive,
                   VoltageDrive)
from .sensorless import SensorlessDrive

__all__ = ["Drive", "VoltageDrive", "CapacitorInsertion", "DCA", "ChargeAmplifier", "Comstock", "PIDDrive",
           "InversePIDrive", "SensorlessDrive"]
