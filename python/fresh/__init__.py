"""fresh: event-RGB fusion for spacecraft pose estimation under harsh lighting.

The package wraps the Rust cores (the private native module ``fresh._fresh``) in plain
Python modules:

- :mod:`fresh.events`: event files and event frames;
- :mod:`fresh.geometry`: EPnP, cross-modal RANSAC, box gating, CMKD, metrics;
- :mod:`fresh.dataset`: the FRESH dataset layout and labels;
- :mod:`fresh.models`: detectors and landmark regressors as ONNX models (ONNX Runtime),
  the shipped defaults, MC dropout;
- :mod:`fresh.train`: the training recipe (optional extra ``fresh[train]``, PyTorch).
- :mod:`fresh.capture`: real-time RGB + event capture, MCAP recording and playback;
- :mod:`fresh.calibration`: checkerboard calibration and the event → RGB warp.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fresh.exceptions import (
    DatasetError,
    EventFileError,
    FreshError,
    FreshInternalError,
    FreshValueError,
)

try:
    __version__ = version("fresh")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0+unknown"

__all__ = [
    "DatasetError",
    "EventFileError",
    "FreshError",
    "FreshInternalError",
    "FreshValueError",
    "__version__",
]
