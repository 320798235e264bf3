"""Typed errors raised by the library; the CLI turns them into one-line messages."""

from __future__ import annotations


class HerdflowError(Exception):
    """Base class of every error herdflow raises on bad input."""


class FieldError(HerdflowError):
    """One field of some input is invalid: ``SOURCE: FIELD: message``, the format of every
    bad-input line.

    :param source: where the input came from (a file name, ``"<scenario>"``, ``"reset"``)
    :param field: the dotted path of the offending field, e.g. ``obstacles[2].polygon``
    :param message: what is wrong with it
    """

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        self.message = message
        super().__init__(f"{source}: {field}: {message}")


class ScenarioError(FieldError):
    """A scenario file (or in-memory scenario) is invalid (``source``: the file name, or
    ``"<scenario>"`` for in-memory data)."""


class ParamsError(FieldError):
    """A parameters file is invalid (``field``: the dotted path of the offending key)."""


class OptionsError(FieldError):
    """Keyword options given to a call are invalid (``source``: what took them, e.g. ``reset``)."""


class OutputError(FieldError):
    """An output path may not or cannot be written: ``PATH: OPTION: message``.

    Raised by the checks of :mod:`herdflow.atomic` before any work starts (and by the
    writers themselves when the disk refuses), so a command that cannot put its output in
    place never runs for minutes first.

    :param source: the output path, as the user gave it
    :param field: what named it (an option such as ``--out``, or a params key)
    :param message: what is wrong and what to do about it
    """


class InvalidValue(HerdflowError):
    """A value of a parameters dataclass is out of range; raised by its ``__post_init__``.

    :func:`herdflow.loader.dataclass_from_section` turns it into a :class:`ParamsError` that
    names the file and the key's whole path.

    :param key: the field of the dataclass
    :param message: what is wrong with it
    """

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")


class ModelError(HerdflowError):
    """A model file cannot be loaded, or the model does not fit the params' env; the CLI
    names the option it came from (``--model: ...``)."""
