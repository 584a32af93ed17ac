"""Write models/coco_yolov5n.pt: the official COCO YOLOv5n weights in the project's safe format.

    python tools/make_coco2d_model.py ../shared/weights/yolov5n.pt models/coco_yolov5n.pt

The official file is read by the allow-listing unpickler (rp.model.weights.load_checkpoint; no
YOLOv5 code runs), rebuilt as the project's YoloModel with the standard Detect head (80 COCO
classes), checked to load back with torch.load(weights_only=True), and saved with imgsz 640
(the official training size). The weights are the YOLOv5 project's (AGPL-3.0); see
models/coco_yolov5n.md.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import torch
from roadside_perception.model.weights import load_checkpoint, save_checkpoint


def main(src: str, dst: str) -> None:
    ckpt = load_checkpoint(src)
    model = ckpt.build_model()
    sha = hashlib.sha256(Path(src).read_bytes()).hexdigest()
    save_checkpoint(dst, model, imgsz=640, grid=None, epoch=ckpt.epoch or 0, train_config={
        "source": f"official YOLOv5n COCO checkpoint {Path(src).name} (sha256 {sha})",
        "license": "AGPL-3.0 (Ultralytics YOLOv5 weights)", "classes": "COCO-80"})
    back = load_checkpoint(dst)
    ref = model.state_dict()
    assert all(torch.equal(back.state_dict[k], v.float()) for k, v in ref.items())
    torch.load(dst, map_location="cpu", weights_only=True)
    print(f"wrote {dst} ({Path(dst).stat().st_size} bytes) from {src}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
