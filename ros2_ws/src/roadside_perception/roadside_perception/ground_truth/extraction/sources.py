"""Frame sources for `uav_extract`: a video file, an image sequence, or an image topic in a bag.

Every source yields ``(index, t_s, bgr)`` with ``t_s`` on the footage's own clock: frame index /
fps for a video or an image sequence (fps from the container, or given), header stamps (minus
the first) for a bag topic. ``start`` skips frames (resume); frames are never reordered.
"""

from __future__ import annotations

import glob
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ...errors import ImageError
from ...stamps import stamp_to_ns

__all__ = ["FrameSource", "open_frames", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


@dataclass
class FrameSource:
    """``kind`` video | images | bag; ``n_frames`` may be None (unknown ahead)."""

    path: Path
    kind: str
    fps: float
    n_frames: int | None
    topic: str | None = None
    _files: tuple[Path, ...] = ()

    def frames(self, start: int = 0, step: int = 1) -> Iterator[tuple[int, float, np.ndarray]]:
        if self.kind == "images":
            yield from self._images(start, step)
        elif self.kind == "bag":
            yield from self._bag(start, step)
        else:
            yield from self._video(start, step)

    def _video(self, start: int, step: int) -> Iterator[tuple[int, float, np.ndarray]]:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ImageError(f"OpenCV cannot open video {str(self.path)!r}")
        try:
            i = 0
            while True:
                if i < start or (i - start) % step:
                    if not cap.grab():
                        return
                    i += 1
                    continue
                ok, img = cap.read()
                if not ok:
                    return
                yield i, i / self.fps, img
                i += 1
        finally:
            cap.release()

    def _images(self, start: int, step: int) -> Iterator[tuple[int, float, np.ndarray]]:
        for i in range(start, len(self._files), step):
            img = cv2.imread(str(self._files[i]), cv2.IMREAD_COLOR)
            if img is None:
                raise ImageError(f"image {str(self._files[i])!r} (frame {i}) cannot be read")
            yield i, i / self.fps, img

    def _bag(self, start: int, step: int) -> Iterator[tuple[int, float, np.ndarray]]:
        from ...bag.reader import open_bag
        from ...image_decode import compressed_msg_to_bgr, image_msg_to_bgr
        t0 = None
        with open_bag(self.path) as bag:
            for i, m in enumerate(bag.messages([str(self.topic)])):
                stamp = stamp_to_ns(m.msg.header.stamp)
                t0 = stamp if t0 is None else t0
                if i < start or (i - start) % step:
                    continue
                dec = compressed_msg_to_bgr if m.msgtype.endswith("CompressedImage") \
                    else image_msg_to_bgr
                yield i, (stamp - t0) * 1e-9, dec(m.msg)


def open_frames(src: str | Path, *, topic: str | None = None, fps: float | None = None
                ) -> FrameSource:
    """A video file, a directory / glob of images, or a bag (directory or .mcap) + ``topic``."""
    text = str(src)
    path = Path(text)
    if any(c in text for c in "*?["):
        files = tuple(Path(f) for f in sorted(glob.glob(text)))
        if not files:
            raise ImageError(f"no image matches {text!r}")
        return FrameSource(path, "images", float(fps or 60.0), len(files), None, files)
    if not path.exists():
        raise ImageError(f"footage {text!r} does not exist (expected a video file, an image "
                         f"directory or glob, or a bag with --topic)")
    if topic is not None:
        from ...bag.reader import open_bag
        with open_bag(path) as bag:
            info = bag.require_topic(topic, ["sensor_msgs/msg/Image",
                                             "sensor_msgs/msg/CompressedImage"])
        return FrameSource(path, "bag", float(fps or info.rate_hz or 60.0), info.count, topic)
    if path.is_dir():
        if (path / "metadata.yaml").exists() or list(path.glob("*.mcap")):
            raise ImageError(f"{text!r} is a bag: name the image topic with --topic")
        files = tuple(sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES))
        if not files:
            raise ImageError(f"directory {text!r} holds no image ({', '.join(IMAGE_SUFFIXES)})")
        return FrameSource(path, "images", float(fps or 60.0), len(files), None, files)
    if path.suffix == ".mcap":
        raise ImageError(f"{text!r} is a bag: name the image topic with --topic")
    cap = cv2.VideoCapture(text)
    if not cap.isOpened():
        raise ImageError(f"OpenCV cannot open {text!r} as a video")
    f = cap.get(cv2.CAP_PROP_FPS)
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    rate = float(fps or (f if f and np.isfinite(f) and f > 0 else 0.0))
    if rate <= 0:
        raise ImageError(f"video {text!r} has no frame rate; give --fps")
    return FrameSource(path, "video", rate, n if n > 0 else None)
