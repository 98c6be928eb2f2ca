"""The CLIs' user-error type and the option checks shared by ``run`` and ``probe``.

Kept out of ``hw_adapter.__main__``: run as ``python -m hw_adapter`` that module is ``__main__``,
and a second import of it would define a second, different ``UsageError``.
"""
from __future__ import annotations


class UsageError(Exception):
    """A configuration problem reported as one line ``hw_adapter: error: ...``, exit status 2."""


def load_regmap(path: str | None):
    """The register map (default if ``path`` is None); UsageError with the map's one-line reason."""
    from .regmap import MapError, load_map

    try:
        return load_map(path)
    except MapError as e:
        raise UsageError(str(e)) from None
