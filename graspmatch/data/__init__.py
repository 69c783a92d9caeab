"""Data bundled with graspmatch: the default template library and the demo scene.

Both are package data, found with :mod:`importlib.resources`, so they are
there in an editable checkout and in an installed wheel alike. The default
library's source is ``graspmatch/data/templates/``; ``graspmatch library
generate`` rebuilds it (docs/library.md).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["default_library", "demo_scene"]


def _bundled(name: str) -> Path:
    return Path(str(resources.files(__name__).joinpath(name)))


def default_library() -> Path:
    """The folder of the default template library (``graspmatch/data/templates``)."""
    return _bundled("templates")


def demo_scene() -> Path:
    """The bundled demo scene: a simulated 640x480 depth view, a labelled ``.npz`` cloud."""
    return _bundled("demo_scene.npz")
