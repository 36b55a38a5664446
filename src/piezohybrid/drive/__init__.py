"""Drives and estimators as per-sample step functions, and the thin classes that configure them."""
from .base import (DCA, CapacitorInsertion, ChargeAmplifier, Comstock, Drive, InversePIDrive, PIDDrive,
                   VoltageDrive)
from .drift_classes import ChargeMap, FusedDCA, LeakyDCA, LowPassBiasDCA, ResetDCA, charge_map_from_model

__all__ = ["Drive", "VoltageDrive", "CapacitorInsertion", "DCA", "ChargeAmplifier", "Comstock", "PIDDrive",
           "InversePIDrive", "LowPassBiasDCA", "ResetDCA", "LeakyDCA", "FusedDCA", "ChargeMap", "charge_map_from_model"]
