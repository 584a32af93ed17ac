"""ONNX export of a model with its decode step, and an onnxruntime session for it.

The exported graph (``torch.onnx.export``, TorchScript exporter, opset 17) maps
``images`` float32 (B, 3, imgsz, imgsz) RGB in [0, 1] (B dynamic, imgsz fixed at export) to
``pred`` float32 (B, N, no): the head's decoded predictions (:meth:`GroundPlaneHead.decode`:
``[p, x̂, ŷ, ŵ, l̂, ψ̂]``; :meth:`Detect2D.decode` for the 2-D head). Score filtering and NMS stay in
numpy (:mod:`rp.detector`), identical for both backends.

Cache (:func:`cached_onnx`): the export of a checkpoint file is written once, atomically, as
``<stem>.<key>.onnx`` beside the checkpoint, where ``key`` hashes the checkpoint's bytes (SHA-256)
with ``imgsz``, the opset, :data:`EXPORT_VERSION` and the torch version, so a changed checkpoint or
exporter never reuses a stale graph. Where the checkpoint's directory is not writable (a read-only
install) the cache is ``$XDG_CACHE_HOME/roadside_perception/onnx`` (default ``~/.cache``);
where neither is, the model is exported in memory on every start (logged). A cached file that
onnxruntime cannot load is exported again and replaced.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from roadside_perception.atomic import write_bytes
from roadside_perception.errors import ModelError
from roadside_perception.model.preprocess import check_imgsz
from roadside_perception.model.yolo import YoloModel

LOG = logging.getLogger(__name__)
OPSET = 17
INPUT_NAME = "images"
OUTPUT_NAME = "pred"
MAX_DEFAULT_THREADS = 4  # a 1-16 GFLOP graph gains little beyond; more oversubscribes cameras
EXPORT_VERSION = 1  # bump when DecodedModel / the export call changes what a graph computes
CACHE_SUBDIR = Path("roadside_perception") / "onnx"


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


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def cache_key(checkpoint_sha256: str, imgsz: int, opset: int = OPSET) -> str:
    """16 hex digits naming the export of one checkpoint at one input size (module docstring)."""
    text = (f"{checkpoint_sha256}|imgsz={imgsz}|opset={opset}|export={EXPORT_VERSION}"
            f"|torch={torch.__version__}")
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/roadside_perception/onnx`` (``~/.cache/...`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / CACHE_SUBDIR


def cache_candidates(checkpoint: str | Path, imgsz: int) -> list[Path]:
    """Where the export of ``checkpoint`` is looked for and written, in order: beside the
    checkpoint, then the user cache directory."""
    ckpt = Path(checkpoint).resolve()
    name = f"{ckpt.stem}.{cache_key(file_sha256(ckpt), imgsz)}.onnx"
    return [ckpt.with_name(name), user_cache_dir() / name]


def cached_onnx(checkpoint: str | Path, model: YoloModel | Callable[[], YoloModel], imgsz: int,
                num_threads: int | None = None, **session_kwargs: Any) -> tuple[Any, str]:
    """An onnxruntime session for ``model`` (loaded from ``checkpoint``; a callable is called
    only when an export is needed) and where its graph came from: ``"cache:<path>"``,
    ``"exported:<path>"`` or ``"exported:memory"``.

    Looks in :func:`cache_candidates`; exports (and writes to the first writable candidate)
    when no cached file loads.
    """
    candidates = cache_candidates(checkpoint, imgsz)
    for path in candidates:
        if path.is_file():
            try:
                return ort_session(path, num_threads, **session_kwargs), f"cache:{path}"
            except Exception as err:  # noqa: BLE001 - a corrupt/truncated cache: export again
                LOG.warning("ONNX cache %s unusable (%s); exporting again", path, err)
    data = export_onnx(model if isinstance(model, YoloModel) else model(), imgsz)
    session = ort_session(data, num_threads, **session_kwargs)
    for path in candidates:
        try:
            write_bytes(path, data)  # concurrent writers: the last complete file wins
        except OSError as err:
            LOG.info("ONNX cache %s not writable (%s)", path.parent, err)
            continue
        LOG.info("exported %s to ONNX cache %s", checkpoint, path)
        return session, f"exported:{path}"
    LOG.warning("no writable ONNX cache for %s (tried %s); exported in memory, the next start "
                "exports again", checkpoint, ", ".join(str(p.parent) for p in candidates))
    return session, "exported:memory"


def default_threads() -> int:
    """The CPUs this process may run on (affinity / cpuset), at most :data:`MAX_DEFAULT_THREADS`.

    Used instead of onnxruntime's own default, which on the 2-vCPU development VM ran like one
    pinned thread: 122 ms a frame against 30 ms with 2 explicit threads, interleaved
    (benchmarks/results/bench_threads.txt)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    return max(1, min(n, MAX_DEFAULT_THREADS))


def ort_session(onnx_model: bytes | str | Path, num_threads: int | None = None, *,
                spinning: bool = False) -> Any:
    """An onnxruntime CPU ``InferenceSession``.

    ``num_threads`` sets the intra-op threads (None: :func:`default_threads`); inter-op is 1
    (the graph is a chain). ``spinning=False`` (default) makes idle pool threads sleep instead
    of busy-waiting after each run, so that between frames they leave the cores to the node's
    other threads, other camera nodes and other processes (benchmarks/results/bench_threads.txt).
    """
    try:
        import onnxruntime as ort
    except ImportError as err:  # pragma: no cover - onnxruntime is in requirements
        raise ModelError("backend 'onnxruntime' needs the onnxruntime package") from err
    opts = ort.SessionOptions()
    opts.inter_op_num_threads = 1
    opts.intra_op_num_threads = int(num_threads) if num_threads is not None else default_threads()
    flag = "1" if spinning else "0"
    opts.add_session_config_entry("session.intra_op.allow_spinning", flag)
    opts.add_session_config_entry("session.inter_op.allow_spinning", flag)
    source = onnx_model if isinstance(onnx_model, bytes) else str(onnx_model)
    return ort.InferenceSession(source, sess_options=opts, providers=["CPUExecutionProvider"])
