"""The exception hierarchy of fresh.

Every error fresh raises on purpose derives from :class:`FreshError`:

- :class:`EventFileError`: an event file is malformed, truncated or of an unknown
  format; the message names the file and the byte offset or line;
- :class:`FreshValueError`: an argument cannot be used (also a ``ValueError``);
- :class:`DatasetError`: a dataset folder or label file is malformed.

The native module raises these same classes (it imports them from here).
"""

from __future__ import annotations

__all__ = ["DatasetError", "EventFileError", "FreshError", "FreshValueError"]


class FreshError(Exception):
    """Base class of every error fresh raises on purpose."""


class EventFileError(FreshError):
    """An event file is malformed, truncated, empty or of an unknown format."""


class FreshValueError(FreshError, ValueError):
    """An argument has the wrong shape, type or value."""


class DatasetError(FreshError):
    """A dataset folder or label file does not follow the FRESH layout."""
