"""Counts in the messages and reports: ``1 episode``, ``2 episodes``."""

from __future__ import annotations


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` and ``noun`` in the number ``n`` takes: ``counted(1, "episode")`` is ``"1 episode"``.

    :param n: the count
    :param noun: the singular
    :param plural: the plural when it is not ``noun + "s"`` (``counted(2, "sheep", "sheep")``)
    """
    return f"{n} {noun if n == 1 else plural or noun + 's'}"
