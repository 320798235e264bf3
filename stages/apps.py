"""The one way the command line's Typer apps are built: click's plain help and errors.

Typer's rich panels import rich, about 0.2 s on every start, and its pretty tracebacks would
hide the one-line messages of :mod:`stages.cli`.
"""

from __future__ import annotations

from typing import Any

import typer


def plain_app(help: str | None = None, **settings: Any) -> typer.Typer:
    """A Typer app with click's plain help, no pretty tracebacks and no shell completion.

    :param help: the app's help text (None: none, as for a single command's wrapper)
    :param settings: other ``typer.Typer`` settings (``name``, ``cls``, ``no_args_is_help``)
    """
    return typer.Typer(
        help=help, rich_markup_mode=None, pretty_exceptions_enable=False, add_completion=False, **settings
    )
