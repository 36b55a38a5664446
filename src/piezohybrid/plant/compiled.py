"""The compiled twin as the loops see it: two named structures of arrays.

``PlantArrays`` holds what a run reads (the discretised network and every stage's
parameters); ``PlantState`` what it updates in place. ``Twin.compile`` builds the
arrays (``CompiledPlant.arrays``), ``CompiledPlant.init_state()`` a state at rest. Numba
takes both as typed named tuples (fields by name in the kernels, cached like any
array argument). A batch's ``engine.stack8`` blocks are the same fields with a member axis.

Follow a preset value by name: ``controller.sample_time`` -> ``elec[EL_TS]``;
``sensing.sensing_resistor`` -> ``Twin.derived()["r_total"]`` (R_T, ch5 eq 4) ->
``elec[EL_RT]`` (the ADC's V_s = R_T i) and the network's resistors (``network.py``).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Hysteresis(NamedTuple):
    """The hysteresis parameters of each electrode: the core's Maxwell-slip elements and the strain's plays.

    hk, hf, hfk (E, nh): slip elastances [V/C], break-away voltages [V] and their ratio f/k [C];
    hmax (E,): sum of hf [V]; htheta (E,): theta of the slip step; shr, shw (E, nsh): strain-play
    thresholds [C] and weights; shfrac (E,): strain-hysteresis fraction. They are fields of
    :class:`PlantArrays`; an ``engine.stack8`` block takes them as this structure, for one electrode
    with the member axis innermost.
    """

    hk: np.ndarray
    hf: np.ndarray
    hfk: np.ndarray
    hmax: np.ndarray
    htheta: np.ndarray
    shr: np.ndarray
    shw: np.ndarray
    shfrac: np.ndarray


#: The network's fields of PlantArrays (before the Hysteresis fields) and the electronics' (after them).
_NETWORK_FIELDS = ("PhiT", "GamT", "CrT", "DrT", "CiT", "DiT", "eidx", "signs")
_ELECTRONICS_FIELDS = ("isens", "elec", "phis", "gams")

PlantArrays = NamedTuple("PlantArrays", [(f, np.ndarray) for f in
                                         _NETWORK_FIELDS + Hysteresis._fields + _ELECTRONICS_FIELDS])
PlantArrays.__module__ = __name__
PlantArrays.__doc__ = """What the loop reads of a compiled plant (``E`` electrodes, ``nz`` states, ``nu`` inputs, ``ny`` outputs).

    PhiT (nz, nz), GamT (nu, nz): the transposed exact-ZOH step of one sub-step; CrT (nz, ny),
    DrT (nu, ny): transposed outputs (the current of each electrode, then terminal voltage,
    source voltage and delivered charge of the sensing electrode, then each mode's displacement);
    CiT, DiT: their first E columns (currents), contiguous; eidx (E, N_EI) int64: index table
    (``kernels.EI_*``); signs (E,): amplifier sign per electrode; then the :class:`Hysteresis`
    fields hk, hf, hfk, hmax, htheta, shr, shw, shfrac; isens (E,): current per command volt
    [A/V] (the current-limit re-solve); elec (N_EL,): the electronics (``electronics.EL_*``);
    phis (4,), gams (2,): the sensor low-pass's ZOH step.
    """


class PlantState(NamedTuple):
    """What a run updates in place: network state z (nz,) and inputs u (nu,), slider positions
    hs (E, nh) [C], strain-play outputs shs (E, nsh) [C], sensor xs (3,): the low-pass's two states
    [m, m/s] and the V_s sample held for after-update ADC timing [V]."""

    z: np.ndarray
    u: np.ndarray
    hs: np.ndarray
    shs: np.ndarray
    xs: np.ndarray

    def __getitem__(self, key):  # st["z"] as well as st.z and st[0]
        return getattr(self, key) if isinstance(key, str) else tuple.__getitem__(self, key)

    def copy(self) -> "PlantState":
        """A deep copy (every array copied)."""
        return PlantState(*(a.copy() for a in self))


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def member_arrays(p, b):
    """Member ``b`` of a batch's PlantArrays (every field with a leading member axis): a view, no copy."""
    return PlantArrays(p.PhiT[b], p.GamT[b], p.CrT[b], p.DrT[b], p.CiT[b], p.DiT[b], p.eidx[b], p.signs[b], p.hk[b],
                       p.hf[b], p.hfk[b], p.hmax[b], p.htheta[b], p.shr[b], p.shw[b], p.shfrac[b], p.isens[b],
                       p.elec[b], p.phis[b], p.gams[b])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def member_state(st, b):
    """Member ``b`` of a batch's PlantState (every field with a leading member axis): a view, no copy."""
    return PlantState(st.z[b], st.u[b], st.hs[b], st.shs[b], st.xs[b])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def member_hysteresis(h, b):
    """Member (or block) ``b`` of a Hysteresis with a leading member axis: a view, no copy."""
    return Hysteresis(h.hk[b], h.hf[b], h.hfk[b], h.hmax[b], h.htheta[b], h.shr[b], h.shw[b], h.shfrac[b])

