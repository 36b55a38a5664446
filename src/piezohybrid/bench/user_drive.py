"""A drive registered the way a user's drive outside the package is, for the bench.

``UserDCA`` subclasses the DCA and sets its own ``step``, a separate ``@njit`` function that
calls the DCA's step: the same arithmetic behind a step function the engine has never seen,
so the loop is compiled for it on its own, as for any user's drive. The bench times it
against the built-in DCA (``user_drive_vs_builtin``).
"""
from numba import njit

from ..drive.dca import DCA, dca_step


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def user_dca_step(state, params, ref, vs, disp, t, out):
    """The DCA's step (``drive.dca.dca_step``), called from a step function of its own."""
    dca_step(state, params, ref, vs, disp, t, out)


class UserDCA(DCA):
    """The DCA with :func:`user_dca_step` as its step (settings as ``DCA``)."""

    step = user_dca_step
    name = "bench_user_dca"
