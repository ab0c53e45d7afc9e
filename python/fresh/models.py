"""Detectors and landmark regressors as ONNX models (ONNX Runtime, no PyTorch).

The contract (``docs/models.md`` has the full schema):

- a **detector** takes an image (N×3×H×W float, or N×H×W×3 with ``layout="NHWC"``, values
  in ``input_range``) and returns ``boxes`` (N×K×4, [x1, y1, x2, y2] in the network
  input's pixels) and ``scores`` (N×K);
- a **landmark regressor** takes a square crop (N×3×S×S) and returns ``heatmaps``
  (N×Z×S/stride×S/stride), one per landmark.

The facts a caller needs (kind, channel, target, number of landmarks, input size,
heatmap stride, input range, pad value, MC dropout, recipe, seed) are stored as
``fresh.*`` keys of the ONNX file's ``metadata_props``, or in a sidecar JSON file
(``model.onnx.json`` or ``model.json``) for a model without them. Loading checks the
graph's inputs and outputs against the metadata and raises :class:`ModelContractError`
naming the mismatch.

Pre- and post-processing follow the authors' pipeline: the box is made square (side
max(w, h)) and scaled ×1.2 about its centre; the crop is cut and resized with one affine
transform (:func:`crop_transform`), padding event crops with grey 127 and RGB with 0;
event frames are folded (IgnorePolarity: \\|v − 127\\| + 127) and repeated to 3
channels; heatmaps are decoded by argmax plus a quarter-pixel shift toward the higher
neighbour (:func:`decode_heatmaps`) and mapped back through the exact inverse transform.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Union

import numpy as np
import numpy.typing as npt

from fresh import _fresh
from fresh.exceptions import FreshValueError

__all__ = [
    "ADAPTED_METHODS",
    "ADAPTED_ROLES",
    "CALIBRATION_METHODS",
    "COLOR_ORDERS",
    "DEFAULT_MODELS_DIR",
    "EVENT_CONTRAST_EPS",
    "HEATMAP_FIELDS",
    "MC_DROPOUT_CHOICES",
    "METADATA_PREFIX",
    "MODEL_ROLES",
    "REFINE_MODES",
    "SCHEMA_VERSION",
    "SCORE_FEATURES",
    "Detection",
    "Detector",
    "LandmarkRegressor",
    "Landmarks",
    "MCLandmarks",
    "ModelContractError",
    "ModelInfo",
    "ScoreCalibration",
    "adapted_roles",
    "available_providers",
    "calibrate_scores",
    "check_image",
    "check_refine",
    "crop_transform",
    "decode_heatmaps",
    "event_contrast",
    "fit_logistic_calibration",
    "fit_score_calibration",
    "fold_polarity",
    "invert_affine",
    "letterbox_transform",
    "list_default",
    "list_models",
    "load_default",
    "make_session",
    "mc_uncertainty",
    "model_roles",
    "parse_score_calibration",
    "pick_mc",
    "prepare_crop",
    "provider_problem",
    "read_info",
    "shrink_factor",
    "square_box",
    "transform_points",
    "warp_crop",
    "write_metadata",
]

PathLike = Union[str, "os.PathLike[str]"]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
Kind = Literal["detector", "landmarks"]
Channel = Literal["rgb", "event"]
Refine = Literal["quarter", "quadratic", "local", "none"]
#: The heatmap decodings of :func:`decode_heatmaps`.
REFINE_MODES: tuple[Refine, ...] = ("quarter", "quadratic", "local", "none")

#: Fields of :class:`ModelInfo` that only landmark models have (their heatmaps): a
#: detector's metadata leaves them out, and reading one ignores them.
HEATMAP_FIELDS: tuple[str, ...] = (
    "num_landmarks",
    "heatmap_stride",
    "refine",
    "mc_mask",
    "mc_rate",
)

#: Prefix of fresh's keys in the ONNX ``metadata_props``.
METADATA_PREFIX = "fresh."
#: Version of the metadata schema written by fresh.
SCHEMA_VERSION = 1
#: Where the shipped default models live (``index.json`` lists them).
DEFAULT_MODELS_DIR = Path(__file__).resolve().parent / "default_models"
#: Grey level of an event frame without events.
EVENT_BACKGROUND = 127


class ModelContractError(FreshValueError):
    """A model file does not follow the contract: missing or inconsistent metadata, or a
    graph whose inputs/outputs do not match it. The message names the file and the
    mismatch."""


# --------------------------------------------------------------------------- metadata


@dataclass(frozen=True)
class ModelInfo:
    """The facts of one model (its metadata).

    Attributes
    ----------
    kind : {"detector", "landmarks"}
    channel : {"rgb", "event"}
        The image the model reads.
    target : str
        Target (object) name, e.g. ``"satty"``.
    input_size : (int, int)
        Network input (height, width), pixels; a landmark crop is square.
    num_landmarks : int
        Z, the number of heatmaps (landmark models; 0 for detectors).
    heatmap_stride : int
        Crop pixels per heatmap cell (landmark models; the paper: 4).
    input_range : (float, float)
        Values that pixel levels 0 and 255 map to (default [0, 1], no normalisation).
    pad_value : int
        Grey level (0–255) of the padding outside the image: 127 for events, 0 for RGB.
    layout : {"NCHW", "NHWC"}
        Input layout.
    mc_dropout : bool
        Whether the graph carries an explicit random dropout mask (MC samples differ).
    mc_samples : int
        Q, the number of MC samples run as one batch (the paper: 32).
    mc_mask : {"graph", "input"}
        Where an MC model's dropout masks come from: ``"graph"``, random ops inside the
        graph (the crop is repeated Q times and the whole net runs per sample);
        ``"input"``, a second graph input ``mask`` (Q×C×h×w, values 0 or 1/(1 − p)) that
        multiplies the features the dropout acts on, drawn by the caller (:meth:`LandmarkRegressor.masks`), so
        the part of the net before them runs once per crop and the Q samples cost only
        what follows (a mask of ones is the deterministic twin).
    mc_rate : float
        p, the dropout rate of an ``"input"``-mask model's masks (0.1).
    box_scale : float
        Square box scale about its centre before cropping (the authors: 1.2).
    refine : {"quarter", "quadratic", "local", "none"}
        The heatmap decoding the model was trained for (:func:`decode_heatmaps`), what a
        :class:`LandmarkRegressor` uses unless told otherwise. Default ``"quarter"``, the
        authors' (argmax plus a quarter cell); fresh's own ``dist``-loss models, trained on
        the expectation of their maps, declare ``"local"``.
    antialias : bool
        Whether inputs that shrink the image (landmark crops, a detector's letterbox) are
        low-pass filtered first, with event contrast kept for edges (:func:`warp_crop`);
        false: the authors' single bilinear warp. A model reads inputs made the way it
        was trained on.
    recipe : str
        Training recipe that produced the weights (free text, e.g. ``"fresh-train-1"``).
    seed : int or None
        Training seed.
    landmark_names : tuple of str
        Optional names of the landmarks.
    accuracy : dict
        Measured accuracy (written by ``scripts/eval_models.py``), free form.
    extra : dict
        Other ``fresh.*`` keys, kept as strings (``adaptation``: :attr:`adaptation`).
    path : Path or None
        The file the model was read from (not part of the metadata).
    """

    kind: Kind
    channel: Channel
    target: str
    input_size: tuple[int, int]
    num_landmarks: int = 0
    heatmap_stride: int = 4
    input_range: tuple[float, float] = (0.0, 1.0)
    pad_value: int = -1  # -1: the channel's default (127 event, 0 RGB)
    layout: Literal["NCHW", "NHWC"] = "NCHW"
    mc_dropout: bool = False
    mc_samples: int = 32
    mc_mask: Literal["graph", "input"] = "graph"
    mc_rate: float = 0.1
    box_scale: float = 1.2
    refine: Refine = "quarter"
    antialias: bool = False
    recipe: str = ""
    seed: int | None = None
    landmark_names: tuple[str, ...] = ()
    accuracy: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)
    path: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.pad_value == -1:
            pad = EVENT_BACKGROUND if self.channel == "event" else 0
            object.__setattr__(self, "pad_value", pad)

    @property
    def adaptation(self) -> dict[str, Any] | None:
        """The record of a test-time-adapted model (``fresh.adaptation``: a JSON object
        such as ``{"method": "rgb-uda", "from": "...-landmarks.onnx", "data": [...],
        "settings": {...}}``, :data:`ADAPTED_METHODS`), or ``None`` for a model trained
        on the synthetic images only. A value that is not a JSON object raises
        :class:`ModelContractError` naming the file."""
        raw = self.extra.get("adaptation")
        if raw is None:
            return None
        try:
            record = json.loads(raw) if isinstance(raw, str) else raw
        except ValueError as e:
            raise ModelContractError(
                f"{self.path or '<metadata>'}: metadata key {METADATA_PREFIX}adaptation is "
                f"not JSON: {e}"
            ) from None
        if not isinstance(record, dict):
            raise ModelContractError(
                f"{self.path or '<metadata>'}: metadata key {METADATA_PREFIX}adaptation must "
                f"be a JSON object, got {type(record).__name__}"
            )
        return record

    @property
    def heatmap_size(self) -> tuple[int, int]:
        """(height, width) of the heatmaps of a landmark model."""
        return (
            self.input_size[0] // self.heatmap_stride,
            self.input_size[1] // self.heatmap_stride,
        )

    def _facts(self) -> dict[str, Any]:
        """The fields as a dict, less ``path`` and, for a detector, the heatmap facts
        (:data:`HEATMAP_FIELDS`), which describe landmark models only."""
        d = asdict(self)
        d.pop("path")
        if self.kind == "detector":
            for k in HEATMAP_FIELDS:
                d.pop(k)
        return d

    def to_metadata(self) -> dict[str, str]:
        """The ``fresh.*`` key/value strings to store in an ONNX file."""
        d = self._facts()
        extra = d.pop("extra")
        out: dict[str, str] = {f"{METADATA_PREFIX}schema": str(SCHEMA_VERSION)}
        for k, v in d.items():
            if v is None or (k == "landmark_names" and not v) or (k == "accuracy" and not v):
                continue
            out[METADATA_PREFIX + k] = _metadata_string(v)
        for k, v in extra.items():
            out[METADATA_PREFIX + k] = str(v)
        return out

    def to_json(self) -> dict[str, Any]:
        """The metadata as a sidecar JSON object (keys without the prefix)."""
        d = self._facts()
        d.update(d.pop("extra"))
        return d

    @classmethod
    def from_mapping(
        cls, values: Mapping[str, Any], *, source: str = "<metadata>", path: Path | None = None
    ) -> ModelInfo:
        """Parses metadata (string values from ONNX, or JSON values from a sidecar)."""
        v = {
            (k[len(METADATA_PREFIX) :] if k.startswith(METADATA_PREFIX) else k): x
            for k, x in values.items()
        }
        v.pop("schema", None)

        def need(key: str) -> Any:
            if key not in v:
                raise ModelContractError(
                    f"{source}: metadata key {METADATA_PREFIX}{key} is missing"
                )
            return v.pop(key)

        def as_json(x: Any) -> Any:
            return json.loads(x) if isinstance(x, str) else x

        def as_bool(x: Any) -> bool:
            if isinstance(x, bool):
                return x
            s = str(x).strip().lower()
            if s in ("true", "1", "yes"):
                return True
            if s in ("false", "0", "no"):
                return False
            raise ValueError(f"not a boolean: {x!r}")

        try:
            kind = str(need("kind"))
            if kind not in ("detector", "landmarks"):
                raise ValueError(f"kind must be 'detector' or 'landmarks', got {kind!r}")
            channel = str(need("channel"))
            if channel not in ("rgb", "event"):
                raise ValueError(f"channel must be 'rgb' or 'event', got {channel!r}")
            size = as_json(need("input_size"))
            size = (
                (int(size), int(size))
                if isinstance(size, (int, float))
                else tuple(int(s) for s in size)
            )
            if len(size) != 2 or min(size) <= 0:
                raise ValueError(f"input_size must be [height, width] > 0, got {size!r}")
            kw: dict[str, Any] = {"kind": kind, "channel": channel, "input_size": size}
            kw["target"] = str(need("target"))
            if kind == "landmarks":
                kw["num_landmarks"] = int(need("num_landmarks"))
                kw["heatmap_stride"] = int(v.pop("heatmap_stride", 4))
                if kw["num_landmarks"] <= 0 or kw["heatmap_stride"] <= 0:
                    raise ValueError("num_landmarks and heatmap_stride must be > 0")
                if size[0] != size[1]:
                    raise ValueError(f"a landmark model's input must be square, got {size}")
            else:
                for k in HEATMAP_FIELDS:
                    v.pop(k, None)
            if "input_range" in v:
                lo, hi = (float(x) for x in as_json(v.pop("input_range")))
                kw["input_range"] = (lo, hi)
            if "pad_value" in v:
                kw["pad_value"] = int(v.pop("pad_value"))
                if not 0 <= kw["pad_value"] <= 255:
                    raise ValueError(f"pad_value must be in 0..255, got {kw['pad_value']}")
            if "layout" in v:
                kw["layout"] = str(v.pop("layout")).upper()
                if kw["layout"] not in ("NCHW", "NHWC"):
                    raise ValueError(f"layout must be NCHW or NHWC, got {kw['layout']!r}")
            if "mc_dropout" in v:
                kw["mc_dropout"] = as_bool(v.pop("mc_dropout"))
            if "mc_samples" in v:
                kw["mc_samples"] = int(v.pop("mc_samples"))
            if "mc_mask" in v:
                kw["mc_mask"] = str(v.pop("mc_mask"))
                if kw["mc_mask"] not in ("graph", "input"):
                    raise ValueError(f"mc_mask must be graph or input, got {kw['mc_mask']!r}")
            if "mc_rate" in v:
                kw["mc_rate"] = float(v.pop("mc_rate"))
                if not 0.0 < kw["mc_rate"] < 1.0:
                    raise ValueError(f"mc_rate must be in (0, 1), got {kw['mc_rate']}")
            if "box_scale" in v:
                kw["box_scale"] = float(v.pop("box_scale"))
            if "refine" in v:
                kw["refine"] = check_refine(str(v.pop("refine")))
            if "antialias" in v:
                kw["antialias"] = as_bool(v.pop("antialias"))
            if "recipe" in v:
                kw["recipe"] = str(v.pop("recipe"))
            if "seed" in v:
                s = v.pop("seed")
                kw["seed"] = None if s in (None, "", "None") else int(s)
            if "landmark_names" in v:
                kw["landmark_names"] = tuple(str(x) for x in as_json(v.pop("landmark_names")))
            if "accuracy" in v:
                kw["accuracy"] = dict(as_json(v.pop("accuracy")))
        except (ValueError, TypeError) as e:
            raise ModelContractError(f"{source}: bad metadata: {e}") from None
        kw["extra"] = {k: (x if isinstance(x, str) else json.dumps(x)) for k, x in v.items()}
        return cls(path=path, **kw)


def _metadata_string(v: Any) -> str:
    """A metadata value as ONNX stores it: booleans as true/false, lists and dicts as
    JSON, the rest as str."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(list(v) if isinstance(v, tuple) else v)
    return str(v)


def check_refine(refine: Any) -> Refine:
    """``refine`` if it names a heatmap decoding of :func:`decode_heatmaps`; else a
    :class:`FreshValueError` naming the choices."""
    if refine not in REFINE_MODES:
        raise FreshValueError(f"refine: expected one of {', '.join(REFINE_MODES)}, got {refine!r}")
    return refine  # type: ignore[no-any-return]


def _sidecar(path: Path) -> Path | None:
    for p in (path.with_name(path.name + ".json"), path.with_suffix(".json")):
        if p.is_file():
            return p
    return None


def read_info(
    path: PathLike,
    *,
    metadata: Mapping[str, Any] | PathLike | None = None,
    session: Any = None,
) -> ModelInfo:
    """The metadata of the ONNX file ``path``.

    Order: ``metadata`` if given (a mapping, or a JSON file); else the file's ``fresh.*``
    metadata_props; else a sidecar ``<path>.json`` / ``<stem>.json``. Raises
    :class:`ModelContractError` when none has the required keys. ``session``: an
    ONNX Runtime session of ``path`` already open (saves loading the file twice).
    """
    import onnxruntime as ort

    p = Path(path)
    if not p.is_file():
        raise FreshValueError(f"{p}: no such model file")
    if metadata is not None:
        if isinstance(metadata, Mapping):
            return ModelInfo.from_mapping(metadata, source=f"{p} (metadata argument)", path=p)
        given = Path(metadata)
        return ModelInfo.from_mapping(_read_json(given), source=str(given), path=p)
    props = _onnx_metadata(p, ort) if session is None else _session_metadata(session)
    if any(k.startswith(METADATA_PREFIX) for k in props):
        return ModelInfo.from_mapping(
            {k: x for k, x in props.items() if k.startswith(METADATA_PREFIX)}, source=str(p), path=p
        )
    side = _sidecar(p)
    if side is not None:
        return ModelInfo.from_mapping(_read_json(side), source=str(side), path=p)
    raise ModelContractError(
        f"{p}: missing metadata: the file has no {METADATA_PREFIX}* metadata_props and no "
        f"sidecar {p.name}.json; describe the model with one (see docs/models.md)"
    )


def write_metadata(path: PathLike, values: Mapping[str, Any]) -> ModelInfo:
    """Sets ``fresh.*`` metadata keys of the ONNX file ``path`` in place (keys with or
    without the prefix; JSON values for lists and dicts) and returns the new
    :class:`ModelInfo`. The merged metadata is checked first, so a bad value is refused
    (:class:`ModelContractError`) with the file left as it was; the file is replaced in
    one rename. Needs the ``onnx`` package (``pip install onnx``)."""
    try:
        import onnx
        from onnx import helper
    except ImportError:
        raise FreshValueError(
            "write_metadata needs the onnx package: pip install onnx (or, from a checkout, "
            "pip install '.[test]')"
        ) from None
    p = Path(path)
    if not p.is_file():
        raise FreshValueError(f"{p}: no such model file")
    try:
        model = onnx.load(str(p))
    except Exception as e:  # onnx raises DecodeError and others
        raise ModelContractError(f"{p}: not an ONNX model: {e}") from None
    meta = {e.key: e.value for e in model.metadata_props}
    for k, x in values.items():
        meta[k if k.startswith(METADATA_PREFIX) else METADATA_PREFIX + k] = _metadata_string(x)
    fresh_meta = {k: x for k, x in meta.items() if k.startswith(METADATA_PREFIX)}
    info = ModelInfo.from_mapping(fresh_meta, source=f"{p} (new metadata)", path=p)
    del model.metadata_props[:]
    helper.set_model_props(model, meta)
    tmp = p.with_name(p.name + ".tmp")
    try:
        onnx.save(model, str(tmp))
        tmp.replace(p)
    finally:
        tmp.unlink(missing_ok=True)  # only left when the save or the rename failed
    return info


def _read_json(p: Path) -> dict[str, Any]:
    try:
        obj = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise ModelContractError(f"{p}: cannot read the sidecar metadata: {e}") from None
    if not isinstance(obj, dict):
        raise ModelContractError(f"{p}: the sidecar metadata must be a JSON object")
    return obj


def _onnx_metadata(p: Path, ort: Any) -> dict[str, str]:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    try:
        sess = ort.InferenceSession(str(p), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # ORT raises its own exception types
        raise ModelContractError(f"{p}: ONNX Runtime cannot load the model: {e}") from None
    return _session_metadata(sess)


def _session_metadata(sess: Any) -> dict[str, str]:
    return dict(sess.get_modelmeta().custom_metadata_map)


# --------------------------------------------------------------------------- sessions


def available_providers() -> list[str]:
    """ONNX Runtime's execution providers installed here."""
    import onnxruntime as ort

    return list(ort.get_available_providers())


def provider_problem() -> str | None:
    """Why ONNX Runtime offers no CUDA provider although ``onnxruntime-gpu`` (the
    ``fresh[gpu]`` extra) is installed, with the command that fixes it; ``None`` when
    there is no such problem. ``onnxruntime`` (fresh's CPU dependency) and
    ``onnxruntime-gpu`` install the same files, and whichever was installed last is
    the one that runs (microsoft/onnxruntime#26996): after ``onnxruntime`` was
    (re)installed, the CPU build runs and every model falls back to the CPU."""
    from importlib import metadata

    try:
        gpu = metadata.version("onnxruntime-gpu")
    except metadata.PackageNotFoundError:
        return None
    if "CUDAExecutionProvider" in available_providers():
        return None
    return (
        f"onnxruntime-gpu {gpu} is installed, but ONNX Runtime offers no CUDA provider: the "
        "CPU package onnxruntime, installed after it, replaced its files; reinstall it "
        f"last: pip install --force-reinstall --no-deps onnxruntime-gpu=={gpu}"
    )


def make_session(
    path: PathLike, *, threads: int | None = None, providers: Sequence[str] | None = None
) -> Any:
    """An ``onnxruntime.InferenceSession`` for ``path``.

    ``providers`` defaults to CUDA when the CUDA provider is installed, then the CPU;
    ``threads`` sets the intra-op thread count (``None``: ONNX Runtime's default).
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads is not None:
        if threads < 1:
            raise FreshValueError(f"threads must be >= 1, got {threads}")
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    if providers is None:
        have = ort.get_available_providers()
        providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in have]
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=list(providers))
    except Exception as e:
        raise ModelContractError(f"{path}: ONNX Runtime cannot load the model: {e}") from None


def _dims(shape: Sequence[Any]) -> list[int | None]:
    return [d if isinstance(d, int) and d > 0 else None for d in shape]


def _check_dim(src: str, what: str, got: int | None, want: int) -> None:
    if got is not None and got != want:
        raise ModelContractError(f"{src}: {what} is {got} in the graph but {want} in the metadata")


def _check_graph(info: ModelInfo, sess: Any, src: str) -> tuple[str, list[str]]:
    """Checks the graph's inputs/outputs against ``info``; returns (input, outputs)."""
    ins = sess.get_inputs()
    mask_input = info.kind == "landmarks" and info.mc_dropout and info.mc_mask == "input"
    if mask_input:
        masks = [i for i in ins if i.name == "mask"]
        if len(ins) != 2 or not masks:
            raise ModelContractError(
                f"{src}: the metadata says mc_mask = input: expected two inputs, the image and "
                f"'mask', the graph has {[i.name for i in ins]}"
            )
        m = _dims(masks[0].shape)
        if len(m) != 4 or not all(isinstance(d, int) and d > 0 for d in m[1:]):
            raise ModelContractError(
                f"{src}: input 'mask' has shape {masks[0].shape}, expected Q×C×h×w with C, h "
                "and w fixed"
            )
        ins = [i for i in ins if i.name != "mask"]
    elif len(ins) != 1:
        raise ModelContractError(f"{src}: expected one input, the graph has {len(ins)}")
    inp = ins[0]
    if "float" not in str(inp.type):
        raise ModelContractError(
            f"{src}: input {inp.name!r} has type {inp.type}, expected a float tensor"
        )
    shape = _dims(inp.shape)
    if len(shape) != 4:
        raise ModelContractError(
            f"{src}: input {inp.name!r} has rank {len(shape)} (shape {inp.shape}), expected rank 4 "
            f"({info.layout})"
        )
    h, w = info.input_size
    if info.layout == "NCHW":
        _check_dim(src, "input channels (dim 1)", shape[1], 3)
        _check_dim(src, "input height (dim 2)", shape[2], h)
        _check_dim(src, "input width (dim 3)", shape[3], w)
    else:
        _check_dim(src, "input height (dim 1)", shape[1], h)
        _check_dim(src, "input width (dim 2)", shape[2], w)
        _check_dim(src, "input channels (dim 3)", shape[3], 3)
    outs = {o.name: o for o in sess.get_outputs()}
    if info.kind == "landmarks":
        o = outs.get("heatmaps") or (next(iter(outs.values())) if len(outs) == 1 else None)
        if o is None:
            raise ModelContractError(
                f"{src}: a landmark model needs an output named 'heatmaps' (or a single output), "
                f"the graph has {sorted(outs)}"
            )
        s = _dims(o.shape)
        if len(s) != 4:
            raise ModelContractError(
                f"{src}: output {o.name!r} has rank {len(s)} (shape {o.shape}), expected N×Z×h×w"
            )
        hh, hw = info.heatmap_size
        _check_dim(src, f"number of landmarks (output {o.name!r} dim 1)", s[1], info.num_landmarks)
        _check_dim(src, f"heatmap height (output {o.name!r} dim 2, input/stride)", s[2], hh)
        _check_dim(src, f"heatmap width (output {o.name!r} dim 3, input/stride)", s[3], hw)
        return inp.name, [o.name]
    for name, rank, last in (("boxes", 3, 4), ("scores", 2, None)):
        if name not in outs:
            raise ModelContractError(
                f"{src}: a detector needs outputs 'boxes' (N×K×4) and 'scores' (N×K); the graph "
                f"has {sorted(outs)}"
            )
        s = _dims(outs[name].shape)
        if len(s) != rank:
            raise ModelContractError(
                f"{src}: output {name!r} has rank {len(s)} (shape {outs[name].shape}), expected {rank}"
            )
        if last is not None:
            _check_dim(src, f"output {name!r} last dim", s[-1], last)
    return inp.name, ["boxes", "scores"]


# --------------------------------------------------------------------------- geometry


def square_box(box: npt.ArrayLike, scale: float = 1.2) -> F64:
    """The square [x1, y1, x2, y2] of side max(w, h)·``scale`` about ``box``'s centre."""
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise FreshValueError(f"box: expected 4 finite numbers [x1, y1, x2, y2], got {box!r}")
    cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    side = max(b[2] - b[0], b[3] - b[1]) * scale
    if not side > 0:
        raise FreshValueError(f"box: empty box {b.tolist()}")
    return np.array([cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2])


def crop_transform(box: npt.ArrayLike, size: int, scale: float = 1.2) -> F64:
    """The 2×3 affine from full-image pixels to the ``size``² crop of ``box``.

    The crop covers the square of side max(w, h)·``scale`` about the box's centre; its
    left/top edge maps to 0 and its side to ``size`` (x' = (x − x0)·size/side).
    Coordinates follow OpenCV's convention (pixel centres at integers), so the same
    matrix drives :func:`cv2.warpAffine` and the keypoints.
    """
    sq = square_box(box, scale)
    k = size / (sq[2] - sq[0])
    return np.array([[k, 0.0, -sq[0] * k], [0.0, k, -sq[1] * k]])


def letterbox_transform(image_size: tuple[int, int], input_size: tuple[int, int]) -> F64:
    """The 2×3 affine that fits a (width, height) image into an (height, width) input,
    keeping the aspect ratio, centred (the detector's resize)."""
    w, h = image_size
    ih, iw = input_size
    k = min(iw / w, ih / h)
    return np.array([[k, 0.0, (iw - w * k) / 2], [0.0, k, (ih - h * k) / 2]])


def invert_affine(A: npt.ArrayLike) -> F64:
    """The exact inverse of a 2×3 affine (x = A⁻¹ x')."""
    a = np.asarray(A, dtype=np.float64)
    m = a[:, :2]
    inv = np.linalg.inv(m)
    return np.concatenate([inv, -(inv @ a[:, 2:])], axis=1)


def transform_points(A: npt.ArrayLike, points: npt.ArrayLike) -> F64:
    """Applies the 2×3 affine ``A`` to (…, 2) points."""
    a = np.asarray(A, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    out: F64 = p @ a[:, :2].T + a[:, 2]
    return out


def fold_polarity(event: npt.ArrayLike) -> U8:
    """IgnorePolarity: |v − 127| + 127, clamped to [127, 255]; greyscale H×W (an
    H×W×3 frame is read from its first channel)."""
    e = np.asarray(event)
    if e.ndim == 3:
        e = e[..., 0]
    if e.ndim != 2:
        raise FreshValueError(f"event frame: expected H×W or H×W×3, got shape {e.shape}")
    v = np.abs(e.astype(np.int16) - EVENT_BACKGROUND) + EVENT_BACKGROUND
    return np.clip(v, EVENT_BACKGROUND, 255).astype(np.uint8)


def _to_rgb_u8(image: npt.ArrayLike, channel: Channel) -> U8:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise FreshValueError(f"image: expected uint8 pixels, got {img.dtype}")
    if channel == "event":
        g = fold_polarity(img)
        return np.repeat(g[..., None], 3, axis=2)
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise FreshValueError(f"RGB image: expected H×W×3, got shape {img.shape}")
    return img


COLOR_ORDERS = ("rgb", "bgr")
"""Channel orders an RGB model's caller may hand over (``color_order=``); OpenCV's
``cv2.imread`` gives ``bgr``."""


def check_image(image: npt.ArrayLike, info: ModelInfo, color_order: str = "rgb") -> U8:
    """The image a model of ``info`` takes, from what the caller has: an RGB model
    takes H×W×3 colour in the order it was trained on (``fresh.color_order``, ``rgb``
    by default; a ``bgr`` image is reordered); an event model takes the H×W event frame
    (an H×W×3 frame with three equal planes is accepted). Anything else is refused with
    a message naming the fix: a greyscale image given to an RGB model, or BGR pixels
    read as RGB, gave keypoints many times worse without a sign."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise FreshValueError(f"image: expected uint8 pixels, got {img.dtype}")
    if color_order not in COLOR_ORDERS:
        raise FreshValueError(f"color_order: expected one of {COLOR_ORDERS}, got {color_order!r}")
    if info.channel == "event":
        if img.ndim == 3 and img.shape[2] in (1, 3):
            if img.shape[2] == 3 and not (
                np.array_equal(img[..., 0], img[..., 1])
                and np.array_equal(img[..., 0], img[..., 2])
            ):
                raise FreshValueError(
                    f"event model ({info.target}): expected the single-channel H×W event frame, "
                    f"got a colour image of shape {img.shape}; pass the event frame, not the RGB one"
                )
            img = img[..., 0]
        if img.ndim != 2:
            raise FreshValueError(
                f"event model ({info.target}): expected an H×W event frame, got shape {img.shape}"
            )
        return img
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        raise FreshValueError(
            f"RGB model ({info.target}): expected an H×W×3 colour image, got a greyscale one "
            f"of shape {img.shape}; the model was trained on colour: pass the colour frame "
            "(or np.repeat(img[..., None], 3, axis=2) to run it on grey anyway)"
        )
    if img.ndim != 3 or img.shape[2] != 3:
        raise FreshValueError(
            f"RGB model ({info.target}): expected an H×W×3 image, got shape {img.shape}"
            + (
                "; drop the alpha channel (img[..., :3])"
                if img.ndim == 3 and img.shape[2] == 4
                else ""
            )
        )
    wanted = str(info.extra.get("color_order", "rgb")).lower()
    if color_order != wanted:
        img = np.ascontiguousarray(img[..., ::-1])
    return img


def _warp(img: U8, A: F64, size: tuple[int, int], pad: int) -> U8:
    import cv2

    h, w = size
    out = cv2.warpAffine(
        img,
        A,
        (w, h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(pad, pad, pad),
    )
    return np.asarray(out, dtype=np.uint8)


def _to_input(crops: U8, info: ModelInfo) -> F32:
    """N×H×W×3 uint8 → the network's float input."""
    lo, hi = info.input_range
    x = crops.astype(np.float32) * np.float32((hi - lo) / 255.0) + np.float32(lo)
    if info.layout == "NCHW":
        x = x.transpose(0, 3, 1, 2)
    return np.ascontiguousarray(x)


def shrink_factor(A: npt.ArrayLike) -> float:
    """Source pixels per output pixel of the similarity ``A`` (> 1: the warp shrinks)."""
    a = np.asarray(A, dtype=np.float64)
    if a.shape != (2, 3) or not np.all(np.isfinite(a)):
        raise FreshValueError(f"A: expected a finite 2×3 affine, got {a.tolist()}")
    det = abs(float(np.linalg.det(a[:, :2])))
    if det < 1e-12:
        raise FreshValueError(f"A: singular affine {a.tolist()}")
    return 1.0 / float(np.sqrt(det))


def _antialiased(
    img: npt.NDArray[Any],
    A: F64,
    size: tuple[int, int],
    s: float,
    border: Any,
    as_float: bool = False,
) -> Any:
    """The crop of ``img`` through ``A`` (shrink ``s`` > 1), low-pass filtered to the
    output's sampling: the part the crop reads is halved by :func:`cv2.pyrDown` while
    the shrink is ≥ 2, then blurred by the rest (Gaussian, σ = ½·√(r² − 1) for the
    remaining shrink r) and warped bilinearly; None when the crop reads no pixel."""
    import cv2

    oh, ow = size
    corners = transform_points(invert_affine(A), [[0, 0], [ow, 0], [0, oh], [ow, oh]])
    m = 5.5 * s + 2.0  # the filters' reach, in source pixels
    h, w = img.shape[:2]
    x0 = int(np.clip(np.floor(corners[:, 0].min() - m), 0, w))
    x1 = int(np.clip(np.ceil(corners[:, 0].max() + m), 0, w))
    y0 = int(np.clip(np.floor(corners[:, 1].min() - m), 0, h))
    y1 = int(np.clip(np.ceil(corners[:, 1].max() + m), 0, h))
    if x1 <= x0 or y1 <= y0:
        return None
    a = A.copy()
    a[:, 2] += A[:, :2] @ np.array([x0, y0], dtype=np.float64)
    src = np.ascontiguousarray(img[y0:y1, x0:x1], dtype=np.float32 if as_float else None)
    r = s
    while r >= 2.0 and min(src.shape[:2]) >= 2:
        src = cv2.pyrDown(src)  # level pixel i is source pixel 2i
        a[:, :2] *= 2.0
        r /= 2.0
    if r > 1.0:
        src = cv2.GaussianBlur(src, (0, 0), 0.5 * float(np.sqrt(r * r - 1.0)))
    return cv2.warpAffine(
        src,
        a,
        (ow, oh),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    )


def warp_crop(
    image: npt.ArrayLike,
    A: npt.ArrayLike,
    size: int | tuple[int, int],
    *,
    channel: Channel,
    pad_value: int | None = None,
    antialias: bool = False,
) -> U8:
    """The crop (H×W×3 uint8; ``size`` = S for S×S, or (H, W)) of ``image`` through the
    2×3 affine ``A``: a landmark crop, or a detector's letterboxed input.

    Event frames are folded (IgnorePolarity) first. ``antialias=False`` is the authors'
    crop: one bilinear :func:`cv2.warpAffine`. When the crop shrinks the image by a
    factor s > 1, that samples one pixel in s along each axis: the one-pixel edges of an
    event frame break into dots or vanish (at 256² crops of close-range boxes s ≈ 3).
    ``antialias=True`` low-pass filters to the output's sampling first (a Gaussian
    pyramid, then σ = ½·√(r² − 1) for the rest r of the shrink) and, for events,
    multiplies the folded contrast by s: a one-pixel edge keeps its contrast at any crop
    scale, an isolated event fades as 1/s.
    """
    a = np.asarray(A, dtype=np.float64)
    pad = (EVENT_BACKGROUND if channel == "event" else 0) if pad_value is None else pad_value
    hw = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
    s = shrink_factor(a)
    if not antialias or s <= 1.0:
        return _warp(_to_rgb_u8(image, channel), a, hw, pad)
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise FreshValueError(f"image: expected uint8 pixels, got {img.dtype}")
    blank = np.full((*hw, 3), pad, dtype=np.uint8)
    if channel == "rgb":
        rgb = _to_rgb_u8(img, "rgb")
        out = _antialiased(rgb, a, hw, s, (pad, pad, pad))
        return blank if out is None else np.asarray(out, dtype=np.uint8)
    if img.ndim == 3:
        img = img[..., 0]
    if img.ndim != 2:
        raise FreshValueError(f"event frame: expected H×W or H×W×3, got shape {img.shape}")
    import cv2

    # the folded contrast |v − 127| (0..128), filtered as float32 (the values of a thin
    # edge's few events become small fractions before the gain)
    dev = np.asarray(cv2.absdiff(np.ascontiguousarray(img), EVENT_BACKGROUND))  # type: ignore[call-overload]
    out = _antialiased(dev, a, hw, s, 0.0, as_float=True)
    if out is None:
        return blank
    g = np.clip(np.float32(EVENT_BACKGROUND) + np.float32(s) * out, 0, 255)
    if pad != EVENT_BACKGROUND:  # blend the padding in by the image's coverage
        ones = np.ones(dev.shape, np.float32)
        cover = np.clip(_antialiased(ones, a, hw, s, 0.0), 0, 1)
        g = g * cover + np.float32(pad) * (1 - cover)
    return np.repeat(np.clip(g + 0.5, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def prepare_crop(
    image: npt.ArrayLike,
    box: npt.ArrayLike,
    *,
    size: int,
    channel: Channel,
    scale: float = 1.2,
    pad_value: int | None = None,
    antialias: bool = False,
) -> tuple[U8, F64]:
    """The landmark crop of ``box``: (size×size×3 uint8, the 2×3 affine full image →
    crop). ``antialias=False``: the authors' (see :func:`warp_crop`)."""
    A = crop_transform(box, size, scale)
    crop = warp_crop(image, A, size, channel=channel, pad_value=pad_value, antialias=antialias)
    return crop, A


# --------------------------------------------------------------------------- decoding


def decode_heatmaps(heatmaps: npt.ArrayLike, refine: Refine = "quarter") -> tuple[F64, F64]:
    """Heatmap peaks: ((…, Z, 2) x, y in heatmap cells, (…, Z) peak values).

    ``refine="quarter"`` (the authors): argmax plus 0.25 cell toward the higher
    neighbour, along x and y separately; ``"quadratic"``: the vertex of the parabola
    through the peak and its two neighbours (sub-pixel, at most ±0.5); ``"local"``: the
    centre of mass of the map in the 5×5 cells around the argmax (values clipped at 0) —
    the matching decoder for maps trained as distributions (soft-argmax; fresh's
    ``dist`` loss), unbiased where the quarter shift rounds to ±0.25; ``"none"``: the
    argmax.
    """
    check_refine(refine)
    # float32 maps stay float32 (the argmax and the gathered values are the same as in
    # float64, without converting Q×Z×h×w values); what is gathered is computed in float64
    hm = np.asarray(heatmaps)
    if hm.dtype not in (np.float32, np.float64):
        hm = hm.astype(np.float64)
    if hm.ndim < 3:
        raise FreshValueError(f"heatmaps: expected (…, Z, h, w), got shape {hm.shape}")
    *lead, h, w = hm.shape
    flat = hm.reshape(-1, h * w)
    idx = np.argmax(flat, axis=1)
    conf = flat[np.arange(flat.shape[0]), idx].astype(np.float64)
    ys, xs = np.divmod(idx, w)
    xy = np.stack([xs, ys], axis=1).astype(np.float64)
    if refine == "local":
        half = 2
        maps = hm.reshape(-1, h, w)
        dy, dx = np.mgrid[-half : half + 1, -half : half + 1]
        yy = np.clip(ys[:, None, None] + dy[None], 0, h - 1)
        xx = np.clip(xs[:, None, None] + dx[None], 0, w - 1)
        inside = (ys[:, None, None] + dy[None] == yy) & (xs[:, None, None] + dx[None] == xx)
        win = maps[np.arange(flat.shape[0])[:, None, None], yy, xx].astype(np.float64)
        win = np.where(inside, np.maximum(win, 0.0), 0.0)
        mass = win.sum(axis=(1, 2))
        ok = mass > 0
        safe = np.where(ok, mass, 1.0)
        xy[:, 0] += np.where(ok, (win * dx[None]).sum(axis=(1, 2)) / safe, 0.0)
        xy[:, 1] += np.where(ok, (win * dy[None]).sum(axis=(1, 2)) / safe, 0.0)
    elif refine != "none":
        maps = hm.reshape(-1, h, w)
        r = np.arange(flat.shape[0])
        for axis, n in ((0, w), (1, h)):
            c = xy[:, axis].astype(np.int64)
            ok = (c > 0) & (c < n - 1)
            lo_i, hi_i = np.clip(c - 1, 0, n - 1), np.clip(c + 1, 0, n - 1)
            if axis == 0:
                lo, hi = maps[r, ys, lo_i], maps[r, ys, hi_i]
            else:
                lo, hi = maps[r, lo_i, xs], maps[r, hi_i, xs]
            lo, hi = lo.astype(np.float64), hi.astype(np.float64)
            if refine == "quarter":
                d = 0.25 * np.sign(hi - lo)
            else:
                denom = lo - 2 * conf + hi
                with np.errstate(divide="ignore", invalid="ignore"):
                    d = np.where(denom < 0, 0.5 * (lo - hi) / denom, 0.0)
                d = np.clip(d, -0.5, 0.5)
            xy[:, axis] += np.where(ok, d, 0.0)
    return xy.reshape(*lead, 2), conf.reshape(lead)


def mc_uncertainty(
    samples_xy: npt.ArrayLike,
    k_sigma: float = 3.0,
    aggregation: Literal["mean", "median"] = "mean",
) -> float:
    """The uncertainty U of (Q, Z, 2) MC keypoints: :func:`fresh.geometry.channel_uncertainty`,
    the one definition (the paper: ``k_sigma=3``, ``"mean"``; the authors' code: 2,
    ``"median"``)."""
    from fresh.geometry import channel_uncertainty

    return channel_uncertainty(samples_xy, k_sigma=k_sigma, aggregation=aggregation)


# --------------------------------------------------------------------------- models

# ONNX Runtime's global seed and the session built from it (LandmarkRegressor MC masks).
_SEED_LOCK = threading.Lock()


@dataclass(frozen=True)
class Detection:
    """A detector's output on one image: boxes sorted by score, full-image pixels."""

    boxes: F64  # (K, 4) [x1, y1, x2, y2]
    scores: F64  # (K,)

    @property
    def box(self) -> F64 | None:
        """The best box, or ``None`` when there is none."""
        return self.boxes[0] if len(self.boxes) else None

    @property
    def score(self) -> float:
        """The best score (0 when there is no box)."""
        return float(self.scores[0]) if len(self.scores) else 0.0


@dataclass(frozen=True)
class Landmarks:
    """Keypoints of one crop.

    Attributes
    ----------
    keypoints : (Z, 2) float64
        Full-image pixels.
    confidence : (Z,) float64
        Heatmap peak value per landmark.
    crop_from_image : (2, 3) float64
        The crop transform used.
    """

    keypoints: F64
    confidence: F64
    crop_from_image: F64


@dataclass(frozen=True)
class MCLandmarks:
    """Q MC-dropout samples of one crop: ``samples`` (Q, Z, 2) full-image pixels,
    ``confidence`` (Q, Z), their ``mean`` and ``std`` (Z, 2)."""

    samples: F64
    confidence: F64
    crop_from_image: F64

    @property
    def mean(self) -> F64:
        out: F64 = self.samples.mean(axis=0)
        return out

    @property
    def std(self) -> F64:
        out: F64 = self.samples.std(axis=0)
        return out

    def uncertainty(
        self, k_sigma: float = 3.0, aggregation: Literal["mean", "median"] = "mean"
    ) -> float:
        """U of these samples (:func:`fresh.geometry.channel_uncertainty`)."""
        return mc_uncertainty(self.samples, k_sigma, aggregation)


class _Model:
    kind: Kind

    def __init__(
        self,
        path: PathLike,
        *,
        metadata: Mapping[str, Any] | PathLike | None = None,
        threads: int | None = None,
        providers: Sequence[str] | None = None,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FreshValueError(f"{self.path}: no such model file")
        self._threads, self._providers = threads, providers
        self.session = make_session(self.path, threads=threads, providers=providers)
        info = read_info(self.path, metadata=metadata, session=self.session)
        if info.kind != self.kind:
            raise ModelContractError(
                f"{self.path}: metadata kind is {info.kind!r}, expected {self.kind!r} for "
                f"{type(self).__name__}"
            )
        self.info = info
        self.input_name, self.output_names = _check_graph(info, self.session, str(self.path))
        inputs = {i.name: i for i in self.session.get_inputs()}
        shape = inputs[self.input_name].shape
        self.static_batch: int | None = shape[0] if isinstance(shape[0], int) else None
        #: An ``mc_mask = input`` model's mask shape (C, h, w) (:attr:`ModelInfo.mc_mask`).
        self.mask_shape: tuple[int, int, int] | None = (
            tuple(inputs["mask"].shape[1:]) if "mask" in inputs else None  # type: ignore[assignment]
        )
        self._ones_mask = (
            None if self.mask_shape is None else np.ones((1, *self.mask_shape), dtype=np.float32)
        )

    def __repr__(self) -> str:
        i = self.info
        return (
            f"{type(self).__name__}({str(self.path)!r}, target={i.target!r}, channel={i.channel!r})"
        )

    def _seeded_session(self, seed: int) -> Any:
        """A new session whose random ops (the MC-dropout masks) draw from ``seed``: ONNX
        Runtime seeds a random op when its kernel is built, from the global seed, so the
        global seed is set and the session built under one lock."""
        import onnxruntime as ort

        with _SEED_LOCK:
            ort.set_seed(int(seed) & 0x7FFF_FFFF)
            return make_session(self.path, threads=self._threads, providers=self._providers)

    def _run(self, x: F32, session: Any = None, mask: F32 | None = None) -> list[Any]:
        """Runs the graph (``session``, default :attr:`session`), splitting ``x`` into the
        static batch size if the graph has one; an ``mc_mask = input`` model gets
        ``mask`` (default: ones, the deterministic twin)."""
        sess = self.session if session is None else session
        feeds: dict[str, Any] = {}
        if self.mask_shape is not None:
            feeds["mask"] = self._ones_mask if mask is None else mask
            if mask is not None:  # one crop, a sample per mask
                return list(sess.run(self.output_names, {self.input_name: x, **feeds}))
        b = self.static_batch
        if b is None or b == x.shape[0]:
            return list(sess.run(self.output_names, {self.input_name: x, **feeds}))
        if x.shape[0] % b:
            raise FreshValueError(
                f"{self.path}: batch {x.shape[0]} is not a multiple of the model's {b}"
            )
        parts = [
            sess.run(self.output_names, {self.input_name: x[i : i + b], **feeds})
            for i in range(0, x.shape[0], b)
        ]
        return [np.concatenate([p[j] for p in parts]) for j in range(len(self.output_names))]


SCORE_FEATURES: tuple[str, ...] = ("logit_score", "event_contrast")
"""What a ``fresh.score_calibration`` may weigh: ``logit_score``, the logit of the
network's score; ``event_contrast``, the box's event contrast (:func:`event_contrast`,
event detectors only)."""

CALIBRATION_METHODS: tuple[str, ...] = ("platt", "logistic")
"""``platt``: ``{"a", "b"}`` on the score's logit alone; ``logistic``: ``{"features",
"weights", "bias"}``, a logistic model on :data:`SCORE_FEATURES`."""

#: Events per pixel added to both densities of :func:`event_contrast`, so that a box and
#: a background without events give a finite contrast (0.1 %, a third of the synthetic
#: sensor's noise floor).
EVENT_CONTRAST_EPS = 1e-3


@dataclass(frozen=True)
class ScoreCalibration:
    """A detector's score calibration: ``sigmoid(Σ weights·features + bias)`` estimates
    the probability that the box has IoU > 0.5 with the target.

    ``method="platt"`` is ``features=("logit_score",)``, ``weights=(a,)``, ``bias=b``.
    """

    method: str
    features: tuple[str, ...]
    weights: tuple[float, ...]
    bias: float

    def __post_init__(self) -> None:
        if self.method not in CALIBRATION_METHODS:
            raise FreshValueError(
                f"score calibration: method must be one of {CALIBRATION_METHODS}, "
                f"got {self.method!r}"
            )
        if not self.features or len(set(self.features)) != len(self.features):
            raise FreshValueError(
                f"score calibration: features must be distinct and not empty, got {self.features}"
            )
        bad = [f for f in self.features if f not in SCORE_FEATURES]
        if bad:
            raise FreshValueError(
                f"score calibration: unknown features {bad} (known: {SCORE_FEATURES})"
            )
        if self.method == "platt" and self.features != ("logit_score",):
            raise FreshValueError("score calibration: platt weighs logit_score alone")
        if len(self.weights) != len(self.features):
            raise FreshValueError(
                f"score calibration: {len(self.weights)} weights for {len(self.features)} features"
            )
        vals = (*self.weights, self.bias)
        if not all(math.isfinite(float(v)) for v in vals):
            raise FreshValueError(f"score calibration: weights and bias must be finite, got {vals}")
        if any(float(w) <= 0 for w in self.weights):
            # a calibrated score must grow with the network's score and the evidence
            raise FreshValueError(
                f"score calibration: weights must be positive (a must be positive for "
                f"platt), got {self.weights}"
            )

    @property
    def needs_image(self) -> bool:
        """True when a feature is measured on the image (not only the score)."""
        return "event_contrast" in self.features

    def to_metadata(self) -> dict[str, Any]:
        """The ``fresh.score_calibration`` value (without the fit's description)."""
        if self.method == "platt":
            return {"method": "platt", "a": self.weights[0], "b": self.bias}
        return {
            "method": self.method,
            "features": list(self.features),
            "weights": list(self.weights),
            "bias": self.bias,
        }


CalibrationLike = ScoreCalibration | tuple[float, float] | None


def parse_score_calibration(raw: Any, source: str = "model") -> ScoreCalibration | None:
    """A detector's ``fresh.score_calibration`` metadata (a JSON string or a mapping:
    ``{"method": "platt", "a": …, "b": …}`` or ``{"method": "logistic", "features":
    […], "weights": […], "bias": …}``, other keys describe the fit and are ignored), or
    ``None`` when there is none. A bad value is a :class:`ModelContractError` naming it."""
    if raw in (None, "", "{}"):
        return None
    try:
        d = json.loads(raw) if isinstance(raw, str) else dict(raw)
        method = d.get("method")
        if method == "platt":
            return ScoreCalibration("platt", ("logit_score",), (float(d["a"]),), float(d["b"]))
        if method == "logistic":
            feats, weights = d["features"], d["weights"]
            if not isinstance(feats, list) or not isinstance(weights, list):
                raise ValueError("features and weights must be lists")
            return ScoreCalibration(
                "logistic",
                tuple(str(f) for f in feats),
                tuple(float(w) for w in weights),
                float(d["bias"]),
            )
        raise ValueError(f"method must be one of {CALIBRATION_METHODS}, got {method!r}")
    except (TypeError, ValueError, KeyError, FreshValueError) as e:
        raise ModelContractError(f"{source}: bad fresh.score_calibration {raw!r}: {e}") from None


def _logit(raw: npt.ArrayLike) -> F64:
    eps = 1e-7
    s = np.clip(np.asarray(raw, dtype=np.float64), eps, 1 - eps)
    return np.asarray(np.log(s) - np.log1p(-s), dtype=np.float64)


def event_contrast(event: npt.ArrayLike, boxes: npt.ArrayLike) -> F64:
    """The event contrast of each box (K×4 [x1, y1, x2, y2], full-image pixels) in an
    H×W event frame: ``log((d_in + ε) / (d_far + ε))``, where ``d_in`` is the share of
    pixels with events (≠ 127) inside the box and ``d_far`` that share outside the box
    grown to twice its width and height about its centre (ε =
    :data:`EVENT_CONTRAST_EPS`). A box on the target is dense against the sensor's noise
    far from it; a box on noise, on a blank region or on a flare's scattered events is
    not. The grown box leaves the target's parts just outside a tight box out of
    ``d_far``. Boxes are clipped to the image; an empty one has ``d_in = 0``."""
    e = np.asarray(event)
    if e.ndim == 3 and e.shape[2] in (1, 3):
        e = e[..., 0]
    if e.ndim != 2:
        raise FreshValueError(f"event_contrast: expected an H×W event frame, got shape {e.shape}")
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if not np.isfinite(b).all():
        raise FreshValueError("event_contrast: boxes must be finite")
    h, w = e.shape
    active = e != EVENT_BACKGROUND
    total = int(np.count_nonzero(active))

    def count(box: F64) -> tuple[int, int]:
        x1, x2 = (round(float(np.clip(v, 0, w))) for v in (box[0], box[2]))
        y1, y2 = (round(float(np.clip(v, 0, h))) for v in (box[1], box[3]))
        if x2 <= x1 or y2 <= y1:
            return 0, 0
        return int(np.count_nonzero(active[y1:y2, x1:x2])), (x2 - x1) * (y2 - y1)

    out = np.zeros(len(b))
    for k, box in enumerate(b):
        n_in, a_in = count(box)
        c, half = (box[:2] + box[2:]) / 2, (box[2:] - box[:2]) / 2
        n_g, a_g = count(np.r_[c - 2 * half, c + 2 * half])
        d_in = n_in / a_in if a_in else 0.0
        a_far = h * w - a_g
        d_far = (total - n_g) / a_far if a_far > 0 else 0.0
        out[k] = math.log((d_in + EVENT_CONTRAST_EPS) / (d_far + EVENT_CONTRAST_EPS))
    return out


def calibrate_scores(
    raw: npt.ArrayLike,
    calibration: CalibrationLike,
    *,
    event_contrast: npt.ArrayLike | None = None,
) -> F64:
    """Calibrated detector scores, ``raw`` unchanged without a calibration.

    ``calibration``: a :class:`ScoreCalibration`, or the ``(a, b)`` of Platt scaling
    (``sigmoid(a·logit(raw) + b)``; ``a = 1, b = 0`` is the identity). A calibration that
    weighs ``event_contrast`` needs it, one value per score (:func:`event_contrast`)."""
    s = np.asarray(raw, dtype=np.float64)
    if calibration is None:
        return s
    cal = (
        calibration
        if isinstance(calibration, ScoreCalibration)
        else ScoreCalibration(
            "platt", ("logit_score",), (float(calibration[0]),), float(calibration[1])
        )
    )
    z = np.full(s.shape, cal.bias, dtype=np.float64)
    for name, wt in zip(cal.features, cal.weights, strict=True):
        if name == "logit_score":
            x = _logit(s)
        else:
            if event_contrast is None:
                raise FreshValueError(
                    "calibrate_scores: this calibration weighs event_contrast; pass "
                    "event_contrast= (fresh.models.event_contrast of the boxes)"
                )
            x = np.asarray(event_contrast, dtype=np.float64)
            if x.shape != s.shape:
                raise FreshValueError(
                    f"calibrate_scores: event_contrast has shape {x.shape}, the scores {s.shape}"
                )
        z = z + wt * x
    return _sigmoid(z)


def _sigmoid(x: npt.ArrayLike) -> F64:
    """1 / (1 + exp(−x)) without overflow."""
    return np.asarray(
        0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, dtype=np.float64))), dtype=np.float64
    )


def _fit_logistic(X: F64, y: F64, prior: F64, l2: float, what: str) -> F64:
    """Maximum-likelihood logistic weights (last column: the bias) by Newton's method,
    with a ridge ``l2·n`` pulling the weights (not the bias) toward ``prior``."""
    n, k = X.shape
    ridge = np.diag(np.r_[np.ones(k - 1), 0.0]) * (l2 * n)
    w = prior.copy()
    for _ in range(200):
        p = _sigmoid(X @ w)
        grad = X.T @ (p - y) + ridge @ (w - prior)
        H = (X * (p * (1 - p))[:, None]).T @ X + ridge + 1e-9 * np.eye(k)
        step = np.linalg.solve(H, grad)
        w = w - step
        if np.abs(step).max() < 1e-10:
            break
    if not np.isfinite(w).all():
        raise FreshValueError(f"{what}: the fit diverged")
    return w


def fit_score_calibration(
    raw_scores: npt.ArrayLike, correct: npt.ArrayLike, *, l2: float = 1e-2
) -> tuple[float, float]:
    """Platt scaling: the ``(a, b)`` for which ``sigmoid(a·logit(score) + b)`` is the
    maximum-likelihood estimate of P(correct) (a box with IoU > 0.5), by Newton's method
    with a small ridge ``l2`` on ``(a - 1, b)`` so that separable data stays finite.
    Needs both outcomes among the samples."""
    s = np.asarray(raw_scores, dtype=np.float64).reshape(-1)
    y = np.asarray(correct, dtype=np.float64).reshape(-1)
    if s.shape != y.shape or len(s) < 2:
        raise FreshValueError("fit_score_calibration: needs matching scores and outcomes")
    if y.min() == y.max():
        raise FreshValueError(
            "fit_score_calibration: the samples need both correct and wrong detections"
        )
    z = _logit(s)
    X = np.stack([z, np.ones_like(z)], axis=1)
    w = np.array([1.0, 0.0])
    prior = np.array([1.0, 0.0])
    for _ in range(100):
        p = _sigmoid(X @ w)
        grad = X.T @ (p - y) + l2 * len(y) * (w - prior)
        H = (X * (p * (1 - p))[:, None]).T @ X + l2 * len(y) * np.eye(2)
        step = np.linalg.solve(H, grad)
        w = w - step
        if np.abs(step).max() < 1e-10:
            break
    if w[0] <= 0:
        raise FreshValueError(
            f"fit_score_calibration: the scores do not rank the detections (slope {w[0]:.3g})"
        )
    return float(w[0]), float(w[1])


def fit_logistic_calibration(
    raw_scores: npt.ArrayLike,
    correct: npt.ArrayLike,
    *,
    event_contrast: npt.ArrayLike,
    l2: float = 1e-3,
) -> ScoreCalibration:
    """A ``logistic`` calibration on the score's logit and the box's event contrast
    (:func:`event_contrast`): the maximum-likelihood estimate of P(correct) (a box with
    IoU > 0.5), with a small ridge ``l2`` on the weights (not the bias) so that
    separable data stays finite. Platt scaling on the score alone cannot make 0.98 mean
    98 % when wrong boxes (few events, a flare) score as high as right ones; the event
    contrast tells them apart. Needs both outcomes; refuses a fit in which a feature
    does not raise the probability (a negative weight)."""
    s = np.asarray(raw_scores, dtype=np.float64).reshape(-1)
    y = np.asarray(correct, dtype=np.float64).reshape(-1)
    c = np.asarray(event_contrast, dtype=np.float64).reshape(-1)
    if s.shape != y.shape or c.shape != s.shape or len(s) < 3:
        raise FreshValueError(
            "fit_logistic_calibration: needs matching scores, outcomes and event contrasts"
        )
    if not np.isfinite(c).all():
        raise FreshValueError("fit_logistic_calibration: event contrasts must be finite")
    if y.min() == y.max():
        raise FreshValueError(
            "fit_logistic_calibration: the samples need both correct and wrong detections"
        )
    X = np.stack([_logit(s), c, np.ones_like(s)], axis=1)
    w = _fit_logistic(X, y, np.zeros(3), l2, "fit_logistic_calibration")
    if (w[:2] <= 0).any():
        raise FreshValueError(
            "fit_logistic_calibration: a feature does not rank the detections "
            f"(weights {w[0]:.3g} on logit_score, {w[1]:.3g} on event_contrast)"
        )
    return ScoreCalibration(
        "logistic", ("logit_score", "event_contrast"), (float(w[0]), float(w[1])), float(w[2])
    )


class Detector(_Model):
    """A detector ONNX model (see the module docs for the contract).

    Scores are calibrated by the model's ``fresh.score_calibration`` when it has one
    (fitted on held-out frames, so that a score estimates the probability that the box
    has IoU > 0.5 with the target: what Alg. 1's thresholds assume; Platt scaling on
    the score, or a logistic model on the score and the box's :func:`event_contrast`);
    ``raw_scores=True`` keeps the network's own.

    Parameters
    ----------
    path : path-like
        The ONNX file.
    metadata : mapping or path-like, optional
        Metadata to use instead of the file's (a mapping, or a sidecar JSON file).
    threads : int, optional
        ONNX Runtime intra-op threads.
    providers : list of str, optional
        Execution providers (default: CUDA when installed, then CPU).
    """

    kind: Kind = "detector"

    def __init__(
        self,
        path: PathLike,
        *,
        metadata: Mapping[str, Any] | PathLike | None = None,
        threads: int | None = None,
        providers: Sequence[str] | None = None,
        raw_scores: bool = False,
    ) -> None:
        super().__init__(path, metadata=metadata, threads=threads, providers=providers)
        cal = parse_score_calibration(self.info.extra.get("score_calibration"), str(self.path))
        if cal is not None and cal.needs_image and self.info.channel != "event":
            raise ModelContractError(
                f"{self.path}: fresh.score_calibration weighs event_contrast, but the model "
                f"is a {self.info.channel} detector"
            )
        self.score_calibration: ScoreCalibration | None = None if raw_scores else cal

    def input_transform(self, image_size: tuple[int, int]) -> F64:
        """The 2×3 affine from a (width, height) image to the network input."""
        return letterbox_transform(image_size, self.info.input_size)

    def preprocess(self, image: npt.ArrayLike, color_order: str = "rgb") -> tuple[F32, F64]:
        """(1×… network input, the 2×3 affine image → input); ``color_order`` of an RGB
        image: ``rgb`` or ``bgr`` (:func:`check_image`)."""
        img = check_image(image, self.info, color_order)
        A = self.input_transform((img.shape[1], img.shape[0]))
        i = self.info
        x = warp_crop(
            img, A, i.input_size, channel=i.channel, pad_value=i.pad_value, antialias=i.antialias
        )
        return _to_input(x[None], self.info), A

    def detect(self, image: npt.ArrayLike, color_order: str = "rgb") -> Detection:
        """Boxes and scores on one H×W×3 RGB (``color_order="bgr"`` for OpenCV's order)
        or H×W event uint8 image, best first."""
        x, A = self.preprocess(image, color_order)
        boxes, scores = self._run(x)
        b = np.asarray(boxes, dtype=np.float64)[0].reshape(-1, 4)
        inv = invert_affine(A)
        full = transform_points(inv, b.reshape(-1, 2, 2)).reshape(-1, 4)
        raw = np.asarray(scores, dtype=np.float64)[0].reshape(-1)
        cal = self.score_calibration
        contrast = None
        if cal is not None and cal.needs_image:
            contrast = event_contrast(check_image(image, self.info, color_order), full)
        s = calibrate_scores(raw, cal, event_contrast=contrast)
        order = np.argsort(-s, kind="stable")
        return Detection(full[order], s[order])


class LandmarkRegressor(_Model):
    """A landmark-heatmap ONNX model (see the module docs for the contract).

    Parameters as for :class:`Detector`. ``refine`` chooses the heatmap decoding
    (:func:`decode_heatmaps`); ``None`` (default): the one the model declares
    (:attr:`ModelInfo.refine`, the authors' quarter shift when it declares none).
    """

    kind: Kind = "landmarks"

    def __init__(
        self,
        path: PathLike,
        *,
        metadata: Mapping[str, Any] | PathLike | None = None,
        threads: int | None = None,
        providers: Sequence[str] | None = None,
        refine: Refine | None = None,
    ) -> None:
        super().__init__(path, metadata=metadata, threads=threads, providers=providers)
        self.refine: Refine = self.info.refine if refine is None else check_refine(refine)
        # the unseeded stream of an mc_mask = input model's masks
        self._mask_rng = np.random.default_rng()

    @property
    def crop_size(self) -> int:
        return self.info.input_size[0]

    def preprocess(
        self, image: npt.ArrayLike, box: npt.ArrayLike, color_order: str = "rgb"
    ) -> tuple[U8, F64]:
        """(size×size×3 uint8 crop, the 2×3 affine image → crop); ``color_order`` of an
        RGB image: ``rgb`` or ``bgr`` (:func:`check_image`)."""
        i = self.info
        return prepare_crop(
            check_image(image, i, color_order),
            box,
            size=self.crop_size,
            channel=i.channel,
            scale=i.box_scale,
            pad_value=i.pad_value,
            antialias=i.antialias,
        )

    def heatmaps(self, crops: U8, *, seed: int | None = None) -> F32:
        """Raw heatmaps (N, Z, h, w) of N×S×S×3 uint8 crops; ``seed`` seeds the MC masks
        of an MC model (a session of its own: the same seed, the same masks)."""
        session = None if seed is None else self._seeded_session(seed)
        out = self._run(_to_input(crops, self.info), session)[0]
        return np.asarray(out, dtype=np.float32)

    def decode(
        self, heatmaps: npt.ArrayLike, A: npt.ArrayLike, refine: Refine | None = None
    ) -> tuple[F64, F64]:
        """((…, Z, 2) keypoints in full-image pixels, (…, Z) peak values) of heatmaps
        (…, Z, h, w) of a crop made by the 2×3 affine ``A`` (image → crop), decoded with
        ``refine`` (default: :attr:`refine`)."""
        xy, conf = decode_heatmaps(heatmaps, self.refine if refine is None else refine)
        crop_xy = xy * self.info.heatmap_stride
        return transform_points(invert_affine(A), crop_xy), conf

    def predict(
        self, image: npt.ArrayLike, box: npt.ArrayLike, color_order: str = "rgb"
    ) -> Landmarks:
        """Keypoints (full-image pixels) of the object in ``box`` ([x1, y1, x2, y2]);
        ``color_order="bgr"`` for an image read by OpenCV."""
        crop, A = self.preprocess(image, box, color_order)
        kp, conf = self.decode(self.heatmaps(crop[None]), A)
        return Landmarks(kp[0], conf[0], A)

    def predict_mc(
        self,
        image: npt.ArrayLike,
        box: npt.ArrayLike,
        samples: int | None = None,
        color_order: str = "rgb",
        *,
        seed: int | None = None,
    ) -> MCLandmarks:
        """Q MC-dropout samples (Q = ``samples`` or the metadata's ``mc_samples``), run as
        one batch. ``seed``: the dropout masks drawn from it, so that the same image, box
        and seed give the same samples bit for bit (masks in the graph: at the cost of
        building a session, tens of ms; an ``mc_mask = input`` model: seeded masks
        (:meth:`masks`), the net run once and its head Q times); ``None``: the shared
        session's or the model's own stream. Raises :class:`ModelContractError` for a
        model without MC dropout."""
        if not self.info.mc_dropout:
            raise ModelContractError(
                f"{self.path}: the metadata says this model carries no MC dropout "
                f"({METADATA_PREFIX}mc_dropout is false); load the MC variant"
            )
        q = self._samples(samples)
        crop, A = self.preprocess(image, box, color_order)
        if self.mask_shape is not None:
            maps = self._masked_maps(crop, self.masks(q, seed))
            kp, conf = self.decode(maps, A)
            return MCLandmarks(kp, conf, A)
        batch = np.repeat(crop[None], q, axis=0)
        kp, conf = self.decode(self.heatmaps(batch, seed=seed), A)
        return MCLandmarks(kp, conf, A)

    def predict_with_mc(
        self,
        image: npt.ArrayLike,
        box: npt.ArrayLike,
        samples: int | None = None,
        color_order: str = "rgb",
        *,
        seed: int | None = None,
    ) -> tuple[Landmarks, MCLandmarks]:
        """The deterministic keypoints and Q MC samples of an ``mc_mask = input`` model
        from one run of its graph: a mask of ones is the deterministic twin, so the
        keypoints are the twin's :meth:`predict`. Other models are refused (their masks
        are inside the graph)."""
        if self.mask_shape is None:
            raise ModelContractError(
                f"{self.path}: predict_with_mc needs a model whose dropout mask is an input "
                f"({METADATA_PREFIX}mc_mask = input)"
            )
        q = self._samples(samples)
        crop, A = self.preprocess(image, box, color_order)
        maps = self._masked_maps(crop, self.masks(q, seed, ones=1))
        kp, conf = self.decode(maps, A)
        return Landmarks(kp[0], conf[0], A), MCLandmarks(kp[1:], conf[1:], A)

    def is_mask_input_twin_of(self, other: LandmarkRegressor) -> bool:
        """Whether this ``mc_mask = input`` model is ``other`` with a mask input: the
        same crop, heatmaps, landmarks and decoding, and with a mask of ones the same
        keypoints as ``other`` on a probe crop (seeded noise), maps within 1e-5 of
        their peak. Then one run of this model with a mask of ones before the Q masks
        (:meth:`predict_with_mc`) gives ``other``'s keypoints and the MC samples
        together, one pass of the net instead of two. Costs one run of each model."""
        if self.mask_shape is None or other.mask_shape is not None:
            return False
        a, b = self.info, other.info
        same = (
            a.input_size == b.input_size
            and a.heatmap_stride == b.heatmap_stride
            and a.num_landmarks == b.num_landmarks
            and a.channel == b.channel
            and self.refine == other.refine
            and a.extra.get("landmarks_3d") == b.extra.get("landmarks_3d")
        )
        if not same:
            return False
        h, w = a.input_size
        probe = np.random.default_rng(0).integers(0, 256, (1, h, w, 3), dtype=np.uint8)
        mine = self._masked_maps(probe[0], self.masks(0, 0, ones=1))
        theirs = np.asarray(other.heatmaps(probe), dtype=np.float32)
        if mine.shape != theirs.shape:
            return False
        scale = float(np.abs(theirs).max()) or 1.0
        if not np.allclose(mine, theirs, rtol=0.0, atol=1e-5 * scale):
            return False
        eye = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return bool(np.array_equal(self.decode(mine, eye)[0], other.decode(theirs, eye)[0]))

    def masks(self, samples: int, seed: int | None = None, *, ones: int = 0) -> F32:
        """Q dropout masks ((``ones`` + Q)×C×h×w, 0 or 1/(1 − p)) of an ``mc_mask =
        input`` model, after ``ones`` masks of ones (the deterministic pass, run in the
        same batch): each value kept when a 16-bit lane of the xoshiro256++ stream of
        ``seed`` falls below round((1 − p)·2¹⁶), p to within 2⁻¹⁶ (drawn in Rust,
        :func:`fresh._fresh.geometry_dropout_masks`: the same seed, the same masks on
        any machine; 4 M values in about 2 ms on one core). ``seed=None`` draws the seed
        from this model's own stream."""
        if self.mask_shape is None:
            raise ModelContractError(f"{self.path}: the model takes no mask input")
        if seed is None:
            seed = int(self._mask_rng.integers(0, 2**63))
        elif int(seed) < 0:
            raise FreshValueError(f"seed must be >= 0, got {seed}")
        if samples < 0 or ones < 0:
            raise FreshValueError(f"samples and ones must be >= 0, got {samples}, {ones}")
        n = int(np.prod(self.mask_shape))
        flat = _fresh.geometry_dropout_masks(
            int(samples), n, float(self.info.mc_rate), int(seed) & (2**64 - 1), int(ones)
        )
        return flat.reshape(ones + samples, *self.mask_shape)

    def _samples(self, samples: int | None) -> int:
        """Q: ``samples``, or the metadata's ``mc_samples``; at least 2."""
        q = self.info.mc_samples if samples is None else samples
        if q < 2:
            raise FreshValueError(f"samples must be >= 2, got {q}")
        return q

    def _masked_maps(self, crop: U8, masks: F32) -> F32:
        out = self._run(_to_input(crop[None], self.info), mask=masks)[0]
        return np.asarray(out, dtype=np.float32)


# --------------------------------------------------------------------------- defaults

McDropout = Literal["head", "trained"]
MC_DROPOUT_CHOICES: tuple[str, ...] = ("head", "trained")
"""Which MC models a pipeline samples: ``"head"``, those whose mask is an input on the
heatmap head's features (:mod:`fresh.mc_head`: one pass of the net per crop, Q heads),
where a folder has them, else the others; ``"trained"``, those with the masks inside
the graph where the net was trained with dropout (the paper's: Q whole passes)."""


MODEL_ROLES: tuple[str, ...] = (
    "detector_event",
    "landmarks_rgb",
    "landmarks_event",
    "detector_rgb",
    "landmarks_rgb_mc",
    "landmarks_event_mc",
)
"""The models a pipeline uses, by role (the fields of :class:`fresh.pipeline.
PipelineModels`); the first three are required. The adapted landmark models of
:data:`ADAPTED_ROLES` come from a folder of their own."""
REQUIRED_ROLES = MODEL_ROLES[:3]

ADAPTED_METHODS: dict[str, Channel] = {"rgb-uda": "rgb", "event-zeta": "event"}
"""The paper's test-time-adapted baselines (RGB-UDA, Event-ζ), each run with a landmark
model fine-tuned on the unlabelled test images of one channel: method → that channel.
Such a model's ``fresh.adaptation`` record (:attr:`ModelInfo.adaptation`) names its
method."""
ADAPTED_ROLES: dict[str, str] = {
    "rgb-uda": "landmarks_rgb_uda",
    "event-zeta": "landmarks_event_zeta",
}
"""The :class:`fresh.pipeline.PipelineModels` field of each adapted method's model."""


def model_roles(
    infos: Sequence[ModelInfo], target: str, mc_dropout: str = "head", *, where: str = "models"
) -> dict[str, ModelInfo]:
    """The model of each role (:data:`MODEL_ROLES`) for ``target`` among ``infos``, the
    MC twins chosen by ``mc_dropout`` (:func:`pick_mc`); raises naming ``where``, the
    target, the roles it lacks and the targets it has models for, when a required role
    has none."""
    roles: dict[str, ModelInfo] = {}
    for info in pick_mc(infos, mc_dropout):
        if info.target != target or info.path is None or "adaptation" in info.extra:
            continue  # an adapted model serves its own method only (adapted_roles)
        mc = info.kind == "landmarks" and info.mc_dropout
        roles.setdefault(f"{info.kind}_{info.channel}" + ("_mc" if mc else ""), info)
    missing = [r.replace("_", " ") for r in REQUIRED_ROLES if r not in roles]
    if missing:
        have = sorted({m.target for m in infos})
        raise FreshValueError(
            f"{where}: no {', '.join(missing)} model for target {target!r} (targets with "
            f"models: {', '.join(have) or 'none'})"
        )
    return roles


def adapted_roles(
    infos: Sequence[ModelInfo], target: str, *, where: str = "models"
) -> dict[str, ModelInfo]:
    """The adapted landmark model of each :data:`ADAPTED_ROLES` role for ``target``
    among ``infos``: deterministic landmark models whose ``fresh.adaptation`` record
    names one of :data:`ADAPTED_METHODS` (the first of each method). A model whose
    channel is not its method's, or whose record names no method, raises
    :class:`ModelContractError` naming the file; none for ``target`` raises naming
    ``where``, the target and what it has."""
    roles: dict[str, ModelInfo] = {}
    for info in infos:
        if info.target != target or info.path is None or info.kind != "landmarks":
            continue
        record = info.adaptation
        if record is None or info.mc_dropout:
            continue
        method = record.get("method")
        if not isinstance(method, str):
            raise ModelContractError(
                f"{info.path}: its {METADATA_PREFIX}adaptation record names no method "
                f"(expected one of {', '.join(ADAPTED_METHODS)})"
            )
        if method not in ADAPTED_METHODS:
            continue
        if info.channel != ADAPTED_METHODS[method]:
            raise ModelContractError(
                f"{info.path}: adapted for {method}, a method of the "
                f"{ADAPTED_METHODS[method]} channel, but it is a {info.channel} model"
            )
        roles.setdefault(ADAPTED_ROLES[method], info)
    if not roles:

        def what(m: ModelInfo) -> str:
            rec = m.adaptation
            how = "not adapted" if rec is None else f"adapted: {rec.get('method')}"
            mc = " MC" if m.kind == "landmarks" and m.mc_dropout else ""
            name = m.path.name if m.path is not None else "?"
            return f"{name} ({m.target} {m.channel}{mc} {m.kind}, {how})"

        have = "; ".join(what(m) for m in infos) or "no models"
        raise FreshValueError(
            f"{where}: no adapted landmark model ({METADATA_PREFIX}adaptation method "
            f"{' or '.join(ADAPTED_METHODS)}) for target {target!r}; it has: {have}"
        )
    return roles


def pick_mc(infos: Sequence[ModelInfo], mc_dropout: str | None) -> list[ModelInfo]:
    """``infos`` in the order a loader takes them: with ``mc_dropout`` "head", MC models
    with an input mask first; with "trained", only those with the mask in the graph;
    ``None``: as given."""
    if mc_dropout is None:
        return list(infos)
    if mc_dropout not in MC_DROPOUT_CHOICES:
        raise FreshValueError(f"mc_dropout must be head or trained, got {mc_dropout!r}")
    if mc_dropout == "trained":
        return [m for m in infos if not m.mc_dropout or m.mc_mask == "graph"]
    return sorted(infos, key=lambda m: 0 if m.mc_mask == "input" else 1)


def _default_index(directory: Path | None = None) -> list[ModelInfo]:
    d = DEFAULT_MODELS_DIR if directory is None else directory
    index = d / "index.json"
    if not index.is_file():
        return []
    obj = _read_json(index)
    out = []
    for entry in obj.get("models", []):
        p = d / entry["file"]
        out.append(ModelInfo.from_mapping(entry["metadata"], source=str(index), path=p))
    return out


def list_models(directory: PathLike) -> list[ModelInfo]:
    """The models of a folder laid out like the shipped one (an ``index.json`` listing
    ONNX files with their metadata), with ``path`` set."""
    d = Path(directory)
    if not (d / "index.json").is_file():
        raise FreshValueError(f"{d}: no index.json (a models folder lists its models there)")
    return _default_index(d)


def list_default() -> list[ModelInfo]:
    """The models shipped with fresh (their metadata, with ``path`` set)."""
    return _default_index()


def load_default(
    target: str,
    channel: Channel,
    kind: Kind,
    mc: bool = False,
    *,
    threads: int | None = None,
    providers: Sequence[str] | None = None,
    mc_dropout: McDropout = "head",
) -> Detector | LandmarkRegressor:
    """A shipped model: ``kind`` "detector" or "landmarks" for ``target`` and ``channel``;
    ``mc=True`` picks the landmark model with the MC-dropout mask: ``mc_dropout="head"``
    the one with dropout on the head's input where there is one
    (:data:`MC_DROPOUT_CHOICES`), ``"trained"`` the one with the masks where the net was
    trained with dropout."""
    found = pick_mc(
        [
            m
            for m in list_default()
            if m.target == target
            and m.channel == channel
            and m.kind == kind
            and (kind == "detector" or m.mc_dropout == mc)
        ],
        mc_dropout if mc else None,
    )
    if not found:
        have = ", ".join(
            f"{m.target}/{m.channel}/{m.kind}{'/mc' if m.mc_dropout else ''}"
            for m in list_default()
        )
        raise FreshValueError(
            f"no shipped {kind} model for target {target!r}, channel {channel!r}"
            f"{' with MC dropout' if mc else ''}; shipped: {have or 'none'}"
        )
    path = found[0].path
    assert path is not None
    if kind == "detector":
        return Detector(path, threads=threads, providers=providers)
    return LandmarkRegressor(path, threads=threads, providers=providers)
