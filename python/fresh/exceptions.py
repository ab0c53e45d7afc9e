"""The exception hierarchy of fresh.

Every error fresh raises on purpose derives from :class:`FreshError`. Malformed event
files raise :class:`EventFileError`; bad arguments raise ``ValueError`` subclasses
(:class:`FreshValueError` is both a ``FreshError`` and a ``ValueError``).
"""

from fresh._fresh import EventFileError, FreshError, FreshValueError

__all__ = ["EventFileError", "FreshError", "FreshValueError"]
