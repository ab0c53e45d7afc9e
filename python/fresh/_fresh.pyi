"""Type stubs of the native module ``fresh._fresh`` (checked by ``mypy.stubtest``)."""

from collections.abc import Iterator
from typing import Any, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "EVENT_DTYPE",
    "TRIGGER_DTYPE",
    "ChunkReader",
    "__version__",
    "detect_format",
    "event_frames",
    "file_info",
    "fresh_events_cli",
    "read_events",
    "save_frames",
    "write_events",
]
__version__: str
EVENT_DTYPE: np.dtype[Any]
TRIGGER_DTYPE: np.dtype[Any]

def read_events(
    path: str, *, width: int | None = None, height: int | None = None
) -> tuple[npt.NDArray[Any], npt.NDArray[Any], int | None, int | None, str]: ...
def file_info(
    path: str, *, width: int | None = None, height: int | None = None
) -> dict[str, Any]: ...
def write_events(
    path: str,
    events: npt.NDArray[Any],
    *,
    format: str,
    triggers: npt.NDArray[Any] | None = None,
    width: int | None = None,
    height: int | None = None,
) -> None: ...
def event_frames(
    events: npt.NDArray[Any],
    *,
    width: int,
    height: int,
    mode: str = "fresh",
    t0_us: int = 0,
    window_us: int = 33333,
    count: int | None = None,
    ends_us: npt.NDArray[np.int64] | None = None,
    contrast: int = 127,
    percentile: float | None = None,
    warp: list[float] | None = None,
) -> tuple[npt.NDArray[Any], npt.NDArray[np.int64], npt.NDArray[np.uint64], int]: ...
def save_frames(
    out: str,
    frames: npt.NDArray[Any],
    windows_us: npt.NDArray[np.int64],
    events_per_frame: npt.NDArray[np.uint64] | None = None,
    first_index: int = 0,
) -> None: ...
def detect_format(path: str) -> str: ...
def fresh_events_cli(argv: list[str]) -> int: ...

@final
class ChunkReader:
    def __new__(
        cls,
        path: str,
        *,
        chunk_size: int | None = None,
        window_us: int | None = None,
        t0_us: int = 0,
        width: int | None = None,
        height: int | None = None,
    ) -> ChunkReader: ...
    @property
    def width(self) -> int | None: ...
    @property
    def height(self) -> int | None: ...
    @property
    def format(self) -> str: ...
    def __iter__(self) -> Iterator[tuple[npt.NDArray[Any], npt.NDArray[Any], int, int]]: ...
    def __next__(self) -> tuple[npt.NDArray[Any], npt.NDArray[Any], int, int]: ...
