"""Names of a package that load on first use (PEP 562), so that importing the package stays
cheap for the commands that need none of its heavy modules."""

from __future__ import annotations

from importlib import import_module
from typing import Any, Callable


def lazy_names(package: str, modules_of: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that imports ``modules_of[name]`` when ``name`` is first read.

    :param package: the package's name, for the error of an unknown attribute
    :param modules_of: each public name and the module that defines it
    """

    def __getattr__(name: str) -> Any:
        if name in modules_of:
            return getattr(import_module(modules_of[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
