"""Run a trained torch network with OpenCV's DNN module, so `locate` need not import torch.

Importing torch costs about 2.5 s on the 2-core machines this runs on: most of a 3 s budget
for a whole `sweeploc locate`. build-site therefore exports each network to ONNX (torch's
TorchScript-based exporter, which needs the `onnx` package) and inference reads it with
cv2.dnn, which gives the same outputs to about 1e-6 (tests/test_cnn.py checks).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ONNX_OPSET = 17


def export_onnx(module, example, path: Path, spatial_dynamic: bool) -> None:
    """Write `module` (a torch nn.Module) to `path`; batch (and H, W) stay dynamic."""
    import torch

    axes = {0: "batch", 2: "height", 3: "width"} if spatial_dynamic else {0: "batch"}
    was_training = module.training
    module.eval()
    with torch.no_grad():
        torch.onnx.export(
            module,
            (example,),
            str(path),
            dynamo=False,
            input_names=["input"],
            output_names=["output"],
            dynamic_axes={"input": axes, "output": axes},
            opset_version=ONNX_OPSET,
        )
    module.train(was_training)


class OnnxNet:
    """A network read from an ONNX file: call it on a float32 NCHW array."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.net = cv2.dnn.readNetFromONNX(str(path))

    def __call__(self, batch: np.ndarray) -> np.ndarray:
        self.net.setInput(np.ascontiguousarray(batch, np.float32))
        return self.net.forward()
