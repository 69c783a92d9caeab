"""Argument types shared by the verbs: counts, seeds and coordinate lists.

Each is an argparse ``type=``: a bad value is bad usage (exit 2) with one line
that names the flag, says what was expected and what came. Negative
coordinates reach these types because the top-level parser joins a coordinate
option to its value first (:func:`graspmatch.cli.join_coordinates`).
"""

from __future__ import annotations

import argparse

import numpy as np

from graspmatch.exceptions import InputError, brief

__all__ = ["SEED_LIMIT", "argument_type", "non_negative_int", "numbers", "positive_int",
           "seed_int"]

#: Seeds are below this: numpy's generators take any non-negative integer, scikit-learn's
#: ``random_state`` (the sampler, the haptics predictor) one below 2**32.
SEED_LIMIT = 2**32


def _integer(text) -> int | None:
    """``text`` as an int, or None when it is not a whole number written in decimal."""
    try:
        return int(str(text).strip())
    except ValueError:  # also a number of more digits than Python converts
        return None


def positive_int(text) -> int:
    """A count: an integer >= 1 (``--k``, ``--n-results``, ``--scenes``, ``--workers`` ...)."""
    value = _integer(text)
    if value is None or value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {brief(text)}")
    return value


def non_negative_int(text) -> int:
    """A count that may be zero: an integer >= 0 (``--min-points``, ``--restarts``)."""
    value = _integer(text)
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {brief(text)}")
    return value


def seed_int(text) -> int:
    """A random seed: an integer in [0, 2**32)."""
    value = _integer(text)
    if value is None or not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(
            f"expected a seed as an integer from 0 to {SEED_LIMIT - 1}, got {brief(text)}")
    return value


def numbers(text, flag: str, sizes, form: str) -> np.ndarray:
    """Comma-separated finite numbers -> float64 (n,), or InputError naming ``flag``.

    Parameters
    ----------
    text : str
        E.g. ``"-0.3,0.2,0.8"``.
    flag : str
        The option, for the message (``"--viewpoint"``).
    sizes : tuple of int
        The counts of numbers accepted.
    form : str
        The expected form, for the message (``"x,y,z in the scene's units"``).
    """
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        vals = []
    if len(vals) not in tuple(sizes) or not np.isfinite(vals).all():
        raise InputError(f"{flag} expects {form} (finite numbers), got {brief(text)}")
    return np.array(vals, dtype=np.float64)


def argument_type(parse, flag: str):
    """``parse`` (text -> value, InputError on bad text) as an argparse type for ``flag``."""

    def convert(text):
        try:
            return parse(text)
        except InputError as exc:
            message = str(exc)
            if message.startswith(flag + " "):  # argparse names the flag already
                message = message[len(flag) + 1:]
            raise argparse.ArgumentTypeError(message) from None

    convert.__name__ = flag.lstrip("-").replace("-", "_")
    return convert
