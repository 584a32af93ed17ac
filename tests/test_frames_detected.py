"""``FrameSource.detected``: each batch decoded and detected in a worker thread gives what
``FrameSource.images`` + ``detect`` give (frames, stamps, failures, ``max_frames``), in order,
with a worker's error re-raised and no thread left behind."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import BagWriter, compressed_image
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic

T0 = 1_700_000_000_000_000_000
TOPIC = "/camera/image_raw/compressed"
BAD = {3, 4, 9, 16}  # frames whose JPEG data is damaged


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("detected") / "bag"
    rng = np.random.default_rng(0)
    with BagWriter(d) as w:
        for i in range(23):
            img = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (0, 0), 2)
            jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            if i in BAD:  # truncated (no end marker) or not JPEG at all
                jpg = jpg[: len(jpg) // 2] if i % 2 else b"not a jpeg at all"
            s = T0 + i * 100_000_000
            w.write(TOPIC, s, compressed_image(s, "cam", jpg))
    return d


def _source(bag: Path, max_frames: int | None) -> FrameSource:
    reader = open_bag(bag)
    return FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), max_frames)


def _detect(images: list[np.ndarray]) -> list[tuple[tuple[int, ...], float]]:
    return [(im.shape, float(im.mean())) for im in images]


@pytest.mark.parametrize("max_frames", [None, 1, 3, 4, 8, 11, 19, 40])
@pytest.mark.parametrize("workers,batch", [(1, 4), (2, 3), (3, 5)])
def test_detected_equals_images_then_detect(bag: Path, max_frames: int | None, workers: int,
                                            batch: int) -> None:
    ref = _source(bag, max_frames)
    want = [(s, d) for stamps, ims in ref.images(batch, 32)
            for s, d in zip(stamps, _detect(ims), strict=True)]
    src = _source(bag, max_frames)
    threads: set[str] = set()

    def detect(images: list[np.ndarray]) -> list[tuple[tuple[int, ...], float]]:
        threads.add(threading.current_thread().name)
        return _detect(images)

    got = [(s, d) for stamps, dets in src.detected(detect, batch, 32, workers)
           for s, d in zip(stamps, dets, strict=True)]
    assert got == want
    assert got and all(d[0] == (24, 32, 3) for _, d in got)  # decoded at 1/2 scale
    assert src.failed == ref.failed and src.hit_max_frames == ref.hit_max_frames
    if max_frames is None or max_frames >= 19:  # 19 frames decode
        assert len(got) == 23 - len(BAD) and sum(src.failed.values()) == len(BAD)
        assert not src.hit_max_frames
    else:
        assert len(got) == max_frames and src.hit_max_frames
    assert threads and all(n.startswith("decode-detect") for n in threads)


def test_detected_reraises_in_order_and_stops_its_threads(bag: Path) -> None:
    frames = [d for _, ims in _source(bag, None).images(8) for d in _detect(ims)]
    broken = frames[5]  # message 7 (3 and 4 are damaged): in the third batch of three messages

    def detect(images: list[np.ndarray]) -> list[tuple[tuple[int, ...], float]]:
        out = _detect(images)
        if broken in out:
            raise ValueError("detector broke")
        return out

    got = []
    with pytest.raises(ValueError, match="detector broke"):
        for _, dets in _source(bag, None).detected(detect, 3, None, 2):
            got.extend(dets)
    assert got == frames[:4]  # the two batches before it, in order
    gen = _source(bag, None).detected(_detect, 2, None, 2)
    next(gen)
    gen.close()  # stops early: the pool is shut down
    assert not [t.name for t in threading.enumerate() if t.name.startswith("decode-detect")]
