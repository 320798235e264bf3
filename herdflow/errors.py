"""Typed errors raised by the library; the CLI turns them into one-line messages."""

from __future__ import annotations


class HerdflowError(Exception):
    """Base class of every error herdflow raises on bad input."""


class ScenarioError(HerdflowError):
    """A scenario file (or in-memory scenario) is invalid.

    :param source: the file name (or ``"<scenario>"`` for in-memory data)
    :param field: the dotted path of the offending field, e.g. ``obstacles[2].polygon``
    :param message: what is wrong with it
    """

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        self.message = message
        super().__init__(f"{source}: {field}: {message}")


class ParamsError(HerdflowError):
    """A parameters file is invalid.

    :param source: the file name
    :param field: the dotted path of the offending key
    :param message: what is wrong with it
    """

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        self.message = message
        super().__init__(f"{source}: {field}: {message}")


class OptionsError(HerdflowError):
    """Keyword options given to a call are invalid.

    :param source: what took the options (e.g. ``reset``)
    :param field: the dotted path of the offending option
    :param message: what is wrong with it
    """

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        self.message = message
        super().__init__(f"{source}: {field}: {message}")


class InvalidValue(HerdflowError):
    """A value of a parameters dataclass is out of range; raised by its ``__post_init__``.

    :func:`herdflow.params.dataclass_from_section` turns it into a :class:`ParamsError` that
    names the file and the key's whole path.

    :param key: the field of the dataclass
    :param message: what is wrong with it
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")
