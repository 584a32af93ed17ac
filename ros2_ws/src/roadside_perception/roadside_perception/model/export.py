"""ONNX export of a model with its decode step, and an onnxruntime session for it.

The exported graph (``torch.onnx.export``, TorchScript exporter, opset 17) maps
``images`` float32 (B, 3, imgsz, imgsz) RGB in [0, 1] (B dynamic, imgsz fixed at export) to
``pred`` float32 (B, N, no): the head's decoded predictions (:meth:`GroundPlaneHead.decode`:
``[p, x̂, ŷ, ŵ, l̂, ψ̂]``; :meth:`Detect2D.decode` for the 2-D head). Score filtering and NMS stay in
numpy (:mod:`rp.detector`), identical for both backends.
"""

from __future__ import annotations

import io
import logging
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from roadside_perception.errors import ModelError
from roadside_perception.model.preprocess import check_imgsz
from roadside_perception.model.yolo import YoloModel

LOG = logging.getLogger(__name__)
OPSET = 17
INPUT_NAME = "images"
OUTPUT_NAME = "pred"


class DecodedModel(nn.Module):
    """``x -> model.decode(model(x))`` as one module (what is exported)."""

    def __init__(self, model: YoloModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model.decode(self.model(x))


def export_onnx(model: YoloModel, imgsz: int, path: str | Path | None = None,
                opset: int = OPSET) -> bytes:
    """Export ``model`` (float32, CPU copy, eval mode) for a square ``imgsz`` input.

    Returns the serialised ONNX model; also writes it to ``path`` when given.
    """
    imgsz = check_imgsz(imgsz)
    wrapper = DecodedModel(_cpu_float_copy(model)).eval()
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TracerWarning / exporter deprecation notices
        torch.onnx.export(
            wrapper, (torch.zeros(1, 3, imgsz, imgsz),), buf, opset_version=opset, dynamo=False,
            input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
        )
    data = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    LOG.debug("exported ONNX (%d bytes, imgsz %d, opset %d)", len(data), imgsz, opset)
    return data


def _cpu_float_copy(model: YoloModel) -> YoloModel:
    clone = YoloModel(model.arch, model.head_cfg)
    clone.load_state_dict({k: v.detach().float().cpu() for k, v in model.state_dict().items()})
    return clone.eval()


def ort_session(onnx_model: bytes | str | Path, num_threads: int | None = None) -> Any:
    """An onnxruntime CPU ``InferenceSession``; ``num_threads`` sets intra-op threads."""
    try:
        import onnxruntime as ort
    except ImportError as err:  # pragma: no cover - onnxruntime is in requirements
        raise ModelError("backend 'onnxruntime' needs the onnxruntime package") from err
    opts = ort.SessionOptions()
    if num_threads is not None:
        opts.intra_op_num_threads = int(num_threads)
        opts.inter_op_num_threads = 1
    source = onnx_model if isinstance(onnx_model, bytes) else str(onnx_model)
    return ort.InferenceSession(source, sess_options=opts, providers=["CPUExecutionProvider"])
