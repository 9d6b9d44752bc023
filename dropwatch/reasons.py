"""One line that says why something failed, for messages built from a caught exception.

``str(exc)`` alone can be empty (``MemoryError()``, ``TimeoutError()``) or a bare key
(``str(KeyError(0))`` is ``0``): a message built from it alone, such as ``cannot start: ``,
would give no reason.
"""

from __future__ import annotations


def error_text(exc: BaseException, typed: bool = True) -> str:
    """``Type: text`` on one line; the type alone when the exception has no text. With
    ``typed=False`` the text alone when it says something by itself (not a KeyError's key)."""
    text = " ".join(str(exc).split())
    if text and not typed and not isinstance(exc, KeyError):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
