"""fresh's training recipe (the optional extra ``fresh[train]``: PyTorch and onnx).

- :mod:`fresh.train.nets`: the heatmap U-Net (dropout p = 0.1) and the CenterNet-style
  detector; the MC-dropout layer that exports as an explicit random mask;
- :mod:`fresh.train.augment`: the paper's augmentations (NumPy/OpenCV);
- :mod:`fresh.train.data`: samples from FRESH-layout ``fresh synth`` training sets, one
  affine per sample for pixels and keypoints;
- :mod:`fresh.train.trainer`: curriculum, checkpoints with resume, validation curves;
- :mod:`fresh.train.export`: ONNX export with fresh's metadata (deterministic and MC).

Only :mod:`~fresh.train.nets`, :mod:`~fresh.train.trainer` and :mod:`~fresh.train.export`
import PyTorch; the command line is ``fresh train``.
"""
