"""The kernels of a surface distribution: their kinds, parameters and codes.

A distribution's kernel is the product of a position kernel (``"triangle"``
or ``"gaussian"``) and an orientation kernel on normals (``"s2p"`` axial,
``"s2"`` directed) or quaternions (``"so3"``); a density is their weighted
sum or their largest (``"sum"``, ``"max"``). The codes are the integers the
compiled kernels (:mod:`graspmatch.native`) take for each name.
"""

from __future__ import annotations

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.native import (MODE_MAX, MODE_SUM, ORIENT_S2, ORIENT_S2P, ORIENT_SO3,
                               POSITION_GAUSSIAN, POSITION_TRIANGLE)

KINDS = ("s2p", "s2", "so3")
POSITION_KERNELS = ("triangle", "gaussian")
MODES = ("sum", "max")

#: orientation kind -> the compiled kernels' code
KIND_CODES = {"s2p": ORIENT_S2P, "s2": ORIENT_S2, "so3": ORIENT_SO3}
#: position kernel -> the compiled kernels' code
POSITION_CODES = {"triangle": POSITION_TRIANGLE, "gaussian": POSITION_GAUSSIAN}
#: density mode -> the compiled kernels' code
MODE_CODES = {"sum": MODE_SUM, "max": MODE_MAX}


def concentration(sigma: float, kind: str) -> float:
    """von Mises-Fisher concentration of an orientation bandwidth.

    The kernel falls to exp(-1) at an angle of ``sigma`` radians between the
    orientations: ``kappa = 1 / (1 - cos(sigma))`` for normals, and
    ``kappa = 1 / (1 - cos(sigma / 2))`` for quaternions (a rotation by
    sigma moves a unit quaternion by sigma / 2 on S^3), as Nuklei defines it.
    """
    half = sigma / 2.0 if kind == "so3" else sigma
    return 1.0 / (1.0 - np.cos(half))


def support_radius(h: float, position_kernel: str) -> float:
    """Radius (metres) beyond which the position kernel of bandwidth h (metres) is zero.

    2h for the triangle kernel, 3h for the truncated Gaussian.
    """
    return (2.0 if position_kernel == "triangle" else 3.0) * h


def check_kind(kind):
    """Raise InputError unless ``kind`` is one of :data:`KINDS`."""
    if kind not in KINDS:
        raise InputError(f"Unknown orientation kind {kind!r}; use one of {KINDS}")


def orientation_width(kind) -> int:
    """Columns of an orientation of this kind: 4 for quaternions, 3 for normals."""
    return 4 if kind == "so3" else 3


def coerce_orientations(orientations, kind, n, name="orientations") -> np.ndarray:
    """Orientations as a float64 array of shape (n, 3) or (n, 4) for ``kind``.

    Parameters
    ----------
    orientations : array-like
        Normals (kinds ``"s2p"``, ``"s2"``) or quaternions wxyz (``"so3"``).
    kind : {"s2p", "s2", "so3"}
    n : int
        The expected number of rows.
    name : str
        What the error messages call them.

    Raises
    ------
    InputError
        On a non-numeric array or the wrong shape, with the hint for the
        other kind when the width fits it.
    """
    o = np.asarray(orientations)
    if not np.issubdtype(o.dtype, np.number):
        raise InputError(f"Expected numeric {name}, got dtype {o.dtype}")
    o = o.astype(np.float64, copy=False)
    d = orientation_width(kind)
    if o.ndim != 2 or o.shape != (n, d):
        hint = ""
        if o.ndim == 2 and o.shape[1] == 4 and d == 3:
            hint = '; pass quaternions with kind="so3"'
        elif o.ndim == 2 and o.shape[1] == 3 and d == 4:
            hint = '; pass normals with kind="s2p" (axial) or kind="s2" (directed)'
        raise InputError(f"Expected {name} with shape ({n}, {d}) for kind={kind!r}, "
                         f"got {o.shape}{hint}")
    return o


def mode_code(mode) -> int:
    """The code of a density mode (``"sum"`` or ``"max"``); InputError on any other."""
    try:
        return MODE_CODES[mode]
    except KeyError:
        raise InputError(f"Unknown mode {mode!r}; use 'sum' or 'max'") from None
