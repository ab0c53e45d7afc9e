"""The exception hierarchy of fresh.

Every error fresh raises on purpose derives from :class:`FreshError`:

- :class:`EventFileError`: an event file is malformed, truncated or of an unknown
  format; the message names the file and the byte offset or line;
- :class:`FreshValueError`: an argument cannot be used (also a ``ValueError``);
- :class:`DatasetError`: a dataset folder or label file is malformed;
- :class:`CaptureWouldBlockError`: a blocking ``push_events`` from the thread that also
  collects the pairs found the ring full and the worker waiting for that thread.

The native module raises these same classes (it imports them from here).
"""

from __future__ import annotations

__all__ = [
    "DatasetError",
    "EventFileError",
    "FreshError",
    "FreshInternalError",
    "FreshValueError",
]


class FreshError(Exception):
    """Base class of every error fresh raises on purpose."""


class EventFileError(FreshError):
    """An event file is malformed, truncated, empty or of an unknown format."""


class FreshValueError(FreshError, ValueError):
    """An argument has the wrong shape, type or value."""


class FreshInternalError(FreshError):
    """A bug in fresh's native code (a Rust panic, with its message). Please report it
    with the message and the call that raised it."""


class DatasetError(FreshError):
    """A dataset folder or label file does not follow the FRESH layout."""


class CaptureWouldBlockError(FreshError):
    """A blocking ``Session.push_events`` would wait forever: the ring is full and the
    worker waits for this same thread to collect pairs. ``accepted`` events of the batch
    went in; collect pairs, then push ``batch[accepted:]``."""

    def __init__(self, message: str, accepted: int = 0) -> None:
        super().__init__(message)
        self.accepted = accepted
