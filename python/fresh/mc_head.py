"""MC dropout on the head: a landmark model whose dropout mask is a graph input.

The paper samples MC dropout through the whole network, Q = 32 times per crop; with
dropout early in the net (fresh's shipped models: in the stem, as the authors' code
places it) every sample costs a whole forward pass. :func:`write_head_mc` turns a
deterministic landmark model into one with dropout (rate p) on the input of its last
convolution, the heatmap head: the graph gains an input ``mask`` (Q×C×h×w, values 0 or
1/(1 − p)) that multiplies those features, so the net before them runs once per crop
and each sample costs only the head (a 1×1 convolution and the spatial softmax for
fresh's nets). A mask of ones gives the deterministic model's maps exactly, so one run
with Q + 1 masks gives the keypoints and the samples
(:meth:`fresh.models.LandmarkRegressor.predict_with_mc`). The masks are drawn by the
caller (:meth:`~fresh.models.LandmarkRegressor.masks`, in Rust), seeded per frame by
the pipeline: the same samples on any machine, with no ONNX Runtime session built per
seed.

The dropout is applied at test time only, on weights trained with dropout elsewhere
(the stem); docs/models.md gives what that does to the uncertainty, measured against
the stem's on held-out sequences (its rank correlation with the true landmark error,
its rise under glare, and the channel that RANSAC-fusion picks).
"""

from __future__ import annotations

from pathlib import Path

from fresh.exceptions import FreshValueError
from fresh.models import METADATA_PREFIX, ModelContractError, read_info

__all__ = ["write_head_mc"]


def write_head_mc(src: Path, dst: Path, *, rate: float = 0.1) -> Path:
    """Writes ``dst``: the deterministic landmark model ``src`` with an input ``mask``
    multiplying the input of its last convolution, and metadata saying so
    (``mc_dropout``, ``mc_mask = input``, ``mc_rate``); the rest of the metadata is
    ``src``'s. Needs ``onnx``."""
    try:
        import onnx
        from onnx import TensorProto, helper, shape_inference
    except ImportError:
        raise FreshValueError("write_head_mc needs onnx: pip install onnx") from None
    if not 0.0 < rate < 1.0:
        raise FreshValueError(f"rate must be in (0, 1), got {rate}")
    info = read_info(src)
    if info.kind != "landmarks" or info.mc_dropout:
        raise FreshValueError(f"{src}: expected a deterministic landmark model")
    model = onnx.load(str(src))
    g = model.graph
    convs = [n for n in g.node if n.op_type == "Conv"]
    if not convs:
        raise ModelContractError(f"{src}: the graph has no convolution to put dropout before")
    head = convs[-1]
    feature = head.input[0]
    inferred = shape_inference.infer_shapes(model)
    dims = None
    for vi in [*inferred.graph.value_info, *inferred.graph.input]:
        if vi.name == feature:
            dims = [
                d.dim_value if d.HasField("dim_value") else None
                for d in vi.type.tensor_type.shape.dim
            ]
    if dims is None or len(dims) != 4 or not all(dims[1:]):
        raise ModelContractError(
            f"{src}: the shape of the head's input {feature!r} is not known (got {dims})"
        )
    g.input.append(helper.make_tensor_value_info("mask", TensorProto.FLOAT, ["Q", *dims[1:]]))
    masked = f"{feature}/mc_masked"
    g.node.insert(list(g.node).index(head), helper.make_node("Mul", [feature, "mask"], [masked]))
    for i, name in enumerate(head.input):
        if name == feature:
            head.input[i] = masked
    meta = {e.key: e.value for e in model.metadata_props}
    meta[f"{METADATA_PREFIX}mc_dropout"] = "true"
    meta[f"{METADATA_PREFIX}mc_mask"] = "input"
    meta[f"{METADATA_PREFIX}mc_rate"] = repr(float(rate))
    recipe = meta.get(f"{METADATA_PREFIX}recipe", "")
    meta[f"{METADATA_PREFIX}recipe"] = f"{recipe}; MC dropout on the head's input (fresh.mc_head)"
    meta.pop(f"{METADATA_PREFIX}accuracy", None)  # measured again for this file
    del model.metadata_props[:]
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    dst = Path(dst)
    tmp = dst.with_name(dst.name + ".partial")
    onnx.save(model, str(tmp))
    tmp.replace(dst)
    read_info(dst)  # the metadata parses
    return dst
