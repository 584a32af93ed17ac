"""``FrameSource.detected``: each batch decoded and detected in a worker thread gives what
``FrameSource.images`` + ``detect`` give (frames, stamps, failures, ``max_frames``), in order,
with a worker's error re-raised and no thread left behind."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from roadside_perception.bag.messages import COMPRESSED_IMAGE, IMAGE
from roadside_perception.bag.messages import image as image_msg
from roadside_perception.bag.reader import open_bag
from roadside_perception.bag.writer import BagWriter, compressed_image
from roadside_perception.errors import BagError
from roadside_perception.evaluation.frames import (
    IMAGE_TYPES,
    FrameSource,
    decode_image,
    decode_onto,
    find_topic,
)
from roadside_perception.model.preprocess import PAD_VALUE, letterbox, to_rgb

REPO = Path(__file__).resolve().parents[1]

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


def _canvas_detect(canvases: np.ndarray) -> list[tuple[tuple[int, ...], float]]:
    return [(c.shape, float(c.astype(np.float64).mean())) for c in canvases]


@pytest.mark.parametrize("max_frames", [None, 4, 11])
def test_detected_on_canvases_equals_images_then_letterbox(bag: Path,
                                                           max_frames: int | None) -> None:
    ref = _source(bag, max_frames)
    want = [d for _, ims in ref.images(3, 32)
            for d in _canvas_detect(np.stack([letterbox(to_rgb(im), 32)[0] for im in ims]))]
    src = _source(bag, max_frames)
    got = [d for _, dets in src.detected(_canvas_detect, 3, 32, 2, canvas=32) for d in dets]
    assert got == want and len(got) == (max_frames or 23 - len(BAD))
    assert src.failed == ref.failed and src.hit_max_frames == ref.hit_max_frames


def _jpeg(h: int, w: int, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (0, 0), 2)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


@pytest.mark.parametrize("kind,h,w,side", [
    ("jpeg", 480, 640, 320),   # 1/2 scale, lands unscaled: decoded straight into the canvas
    ("jpeg", 240, 320, None),  # full size, lands unscaled
    ("jpeg", 640, 480, 320),   # portrait: not full rows, decoded then copied
    ("jpeg", 600, 800, 320),   # 1/2 scale is 400 x 300: scaled down onto the canvas
    ("jpeg", 48, 64, 320),     # enlarged
    ("png", 480, 640, 320),
    ("bgr8", 240, 320, None), ("rgb8", 120, 160, None), ("mono8", 240, 320, None),
])
def test_decode_onto_equals_decode_then_letterbox(kind: str, h: int, w: int,
                                                  side: int | None) -> None:
    rng = np.random.default_rng(1)
    raw = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (0, 0), 2)
    if kind in ("jpeg", "png"):
        data = _jpeg(h, w) if kind == "jpeg" else cv2.imencode(".png", raw)[1].tobytes()
        msg, msgtype = compressed_image(1, "cam", data, kind), COMPRESSED_IMAGE
    else:
        arr = raw[..., 0] if kind == "mono8" else raw
        msg, msgtype = image_msg(1, "cam", arr, kind), IMAGE
    want = letterbox(to_rgb(decode_image(msg, msgtype, side)), 320)[0]
    canvas = np.full((320, 320, 3), PAD_VALUE, np.uint8)
    decode_onto(canvas, msg, msgtype, side)
    np.testing.assert_array_equal(canvas, want)


def test_decode_onto_writes_a_fitting_jpeg_in_place_and_names_a_bad_one(monkeypatch) -> None:
    import roadside_perception.evaluation.frames as frames

    copies = []
    real = frames.letterbox_into
    monkeypatch.setattr(frames, "letterbox_into",
                        lambda c, im: copies.append(not np.may_share_memory(c, im)) or
                        real(c, im))
    canvas = np.full((320, 320, 3), PAD_VALUE, np.uint8)
    decode_onto(canvas, compressed_image(1, "cam", _jpeg(480, 640)), COMPRESSED_IMAGE, 320)
    assert copies == [False]  # the decoded image *is* the canvas's rows
    with pytest.raises(BagError, match="corrupt_compressed"):
        decode_onto(canvas, compressed_image(1, "cam", _jpeg(480, 640)[:5000]),
                    COMPRESSED_IMAGE, 320)


def test_canvas_path_detects_what_the_image_path_detects_with_the_bundled_model() -> None:
    from roadside_perception.pipeline import build_perception

    p = build_perception(REPO / "models" / "default.pt", site_id="t", sensor_id="t",
                         num_threads=1)
    assert p.canvas_size == 320
    bag = REPO / "bags" / "sample" / "bag"
    a = [x for s, d in _source(bag, 24).detected(p.detect, 8, p.jpeg_min_long_side_px, 2)
         for x in zip(s, d, strict=True)]
    b = [x for s, d in _source(bag, 24).detected(p.detect_canvases, 8,
                                                 p.jpeg_min_long_side_px, 2, p.canvas_size)
         for x in zip(s, d, strict=True)]
    assert len(a) == 24 and sum(len(d) for _, d in a) > 24 and a == b
    # and what one thread detecting batch after batch gets (each thread has its own reused
    # input buffer: two at once must not share one)
    c = [x for s, ims in _source(bag, 24).images(8, p.jpeg_min_long_side_px)
         for x in zip(s, p.detect(ims), strict=True)]
    assert a == c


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


@pytest.mark.parametrize("max_frames", [None, 4, 11])
@pytest.mark.parametrize("workers,batch", [(1, 4), (2, 3), (3, 2)])
def test_then_runs_in_bag_order_one_batch_at_a_time_in_the_pool(
        bag: Path, max_frames: int | None, workers: int, batch: int) -> None:
    """``then`` gets every detected frame once, in bag order, never two batches at once, in the
    pool's threads (so the caller only reads the bag), and its results are what is yielded,
    also when later batches are detected before the first (it is slow below)."""
    ref = _source(bag, max_frames)
    want = [s for stamps, _ in ref.images(batch, 32) for s in stamps]
    seen: list[int] = []
    running = threading.Lock()
    where: set[str] = set()
    first = threading.Event()

    def detect(images: list[np.ndarray]) -> list[tuple[tuple[int, ...], float]]:
        if not first.is_set():  # the first batch finishes last
            first.set()
            threading.Event().wait(0.2)
        return _detect(images)

    def then(stamps: list[int], dets: list[object]) -> list[tuple[int, object]]:
        assert stamps and running.acquire(blocking=False)  # never two at once
        try:
            where.add(threading.current_thread().name)
            seen.extend(stamps)
            return [(s, d) for s, d in zip(stamps, dets, strict=True)]
        finally:
            running.release()

    src = _source(bag, max_frames)
    got = [(s, r) for stamps, res in src.detected(detect, batch, 32, workers, then=then)
           for s, r in zip(stamps, res, strict=True)]
    assert [s for s, _ in got] == want == seen
    assert all(r[0] == s for s, r in got)  # then's results, frame by frame
    assert where and all(n.startswith("decode-detect") for n in where)
    assert src.failed == ref.failed and src.hit_max_frames == ref.hit_max_frames


def test_then_error_is_reraised_in_order_and_stops_the_stage(bag: Path) -> None:
    """An exception of ``then`` comes out at its batch, after the batches before it; no later
    batch is passed to ``then``; no thread is left; a wrong result count is an error."""
    calls: list[list[int]] = []

    def then(stamps: list[int], dets: list[object]) -> list[object]:
        calls.append(stamps)
        if len(calls) == 3:
            raise ValueError("tracker broke")
        return list(dets)

    got = []
    with pytest.raises(ValueError, match="tracker broke"):
        for stamps, _ in _source(bag, None).detected(_detect, 3, None, 2, then=then):
            got.extend(stamps)
    assert len(calls) == 3 and got == calls[0] + calls[1]
    assert not [t.name for t in threading.enumerate() if t.name.startswith("decode-detect")]
    with pytest.raises(ValueError, match="then returned 0 results for 3 frames"):
        list(_source(bag, None).detected(_detect, 3, None, 2, then=lambda s, d: []))
