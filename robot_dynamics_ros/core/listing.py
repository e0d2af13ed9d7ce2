"""Names in a log line or an error text, at most a few of them.

Refusals name what they refuse ("command_joints not in the model: j0, j1, ..."), and what
they name can come from a peer: a parameter set with 100 000 unknown names made one 789 KB
log line, and an error response as long (found by a hostile review). :func:`listed` keeps
the first ones and says how many more there are.
"""

from __future__ import annotations

from collections.abc import Iterable

#: Most names :func:`listed` shows.
SHOWN = 12


def listed(names: Iterable[object], limit: int = SHOWN) -> str:
    """``names`` joined by ", ", the first ``limit`` of them and a count of the rest.

    Example::

        >>> listed(["a", "b"])
        'a, b'
        >>> listed([f"j{index}" for index in range(5)], limit=2)
        'j0, j1 and 3 more'
    """
    shown, rest = [], 0
    for name in names:
        if len(shown) < limit:
            shown.append(str(name))
        else:
            rest += 1
    return ", ".join(shown) + (f" and {rest} more" if rest else "")


def shown(value: object, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (with its length) when longer.

    Example::

        >>> shown("stop")
        "'stop'"
        >>> shown("x" * 1000, limit=10)
        "'xxxxxxxx... (1002 characters)"
    """
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 1]}... ({len(text)} characters)"
