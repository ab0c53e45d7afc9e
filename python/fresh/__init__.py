"""fresh: event-RGB fusion for spacecraft pose estimation under harsh lighting.

The package wraps the Rust cores (``fresh._fresh``) in plain Python modules:

- :mod:`fresh.events`: event files, event frames;
- :mod:`fresh.geometry`: EPnP, cross-modal RANSAC, box gating, CMKD, metrics;
- :mod:`fresh.dataset`: the FRESH dataset layout and labels.
"""

from fresh._fresh import __version__
from fresh.exceptions import EventFileError, FreshError

__all__ = ["EventFileError", "FreshError", "__version__"]
