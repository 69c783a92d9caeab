"""Lazy package exports: a package's public names, imported on first use.

The packages whose modules pull in heavy libraries (open3d, trimesh, fcl,
pinocchio, matplotlib) list their public names in a table instead of importing
them, so ``import graspmatch`` and ``graspmatch --help`` stay light.
"""

from __future__ import annotations

import importlib

__all__ = ["lazy_exports"]


def lazy_exports(package: str, table: dict, namespace: dict):
    """``__getattr__`` and ``__dir__`` for a package that exports ``table`` lazily.

    Parameters
    ----------
    package : str
        The package's name, for the error message.
    table : dict of str to str
        Public name -> the module that defines it.
    namespace : dict
        The package's ``globals()``: a name, once imported, is cached there.

    Returns
    -------
    getattr, dir : callable
        To assign to the package's ``__getattr__`` and ``__dir__``.
    """

    def __getattr__(name):
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(namespace.get("__all__", ())))

    return __getattr__, __dir__
