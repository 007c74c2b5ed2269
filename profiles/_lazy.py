"""Names of a package loaded on first use (PEP 562), shared by the stage packages' __init__ modules.

So that importing a light module (the command line's option lists) does not
import numpy, scipy, numba, OpenCV and nlopt behind it.
"""

from __future__ import annotations

from importlib import import_module


def attach(package: str, where: dict[str, str], namespace: dict):
    """(__getattr__, __dir__) for ``package`` whose public ``name`` lives in submodule ``where[name]``.

    A loaded name is stored in ``namespace`` (the package's globals), so it is
    looked up only once; an unknown name may be a submodule.
    """

    def __getattr__(name: str):
        mod = where.get(name)
        if mod is None:
            try:
                return import_module(f"{package}.{name}")
            except ModuleNotFoundError as exc:
                if exc.name != f"{package}.{name}":
                    raise
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(import_module(f"{package}.{mod}"), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(where))

    return __getattr__, __dir__
