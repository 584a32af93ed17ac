"""Frames out of a bag: the image topic (decoded in batches) or recorded vehicle states.

Image topic: ``sensor_msgs/msg/CompressedImage`` (JPEG/PNG, decoded with ``cv2.imdecode``) or
``sensor_msgs/msg/Image`` (``bgr8``, ``rgb8``, ``mono8``, ``bgra8``, ``rgba8``); images are
returned as BGR uint8 (H, W, 3). Auto-detection picks the only image topic, else the one whose
name contains ``image`` with the most messages. The frame stamp is the message header stamp
(capture time), or the bag time when the header stamp is zero.

Recorded runs: ``std_msgs/msg/String`` messages holding ``VehicleStateArray`` JSON (the
``vehicle_states`` topic written by ``bag_tool record``); the stamp is the array's header stamp.

Frames that fail to decode are counted per reason in :attr:`FrameSource.failed` and skipped.

:func:`prefetch` runs an iterator (bag reading + JPEG decoding) in a worker thread, a few
batches ahead, so that decoding overlaps inference (both release the GIL); :func:`ordered_map`
runs the batched detection in several threads and hands the results back in order.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

import numpy as np
from roadside_msgs_py import MessageError, VehicleStateArray

from ..bag.messages import COMPRESSED_IMAGE, IMAGE, STRING
from ..bag.reader import BagReader, TopicInfo
from ..errors import BagError
from ..image_decode import (
    BadImageMessage,
    compressed_msg_to_bgr,
    compressed_msg_to_rgb,
    image_msg_to_bgr,
)
from ..model.preprocess import PAD_VALUE, letterbox_into, letterbox_slot, to_rgb
from ..stamps import stamp_to_ns

log = logging.getLogger(__name__)

IMAGE_TYPES = (COMPRESSED_IMAGE, IMAGE)
T = TypeVar("T")
U = TypeVar("U")
_END = object()

def find_topic(reader: BagReader, topic: str | None, msgtypes: tuple[str, ...],
               hint: str) -> TopicInfo:
    """The requested topic (checked) or the auto-detected one; BagError lists what is present."""
    if topic is not None:
        return reader.require_topic(topic, msgtypes)
    topics = reader.topics()
    cands = [i for i in topics.values() if i.msgtype in msgtypes]
    if len(cands) > 1:
        named = [i for i in cands if hint in i.topic]
        cands = sorted(named or cands, key=lambda i: -i.count)
    if not cands:
        present = ", ".join(f"{t} [{i.msgtype}]" for t, i in topics.items()) or "none"
        raise BagError(f"bag {str(reader.path)!r} has no topic of type {list(msgtypes)}; "
                       f"present: {present}")
    return reader.require_topic(cands[0].topic, msgtypes)   # names an undecodable encoding


def decode_image(msg: Any, msgtype: str, min_long_side_px: int | None = None) -> np.ndarray:
    """BGR uint8 (H, W, 3) from an image message (the node's decoder, :mod:`rp.image_decode`;
    a JPEG at a reduced DCT scale for ``min_long_side_px``, see
    :func:`rp.image_decode.jpeg_scale_factor`); BagError naming the problem."""
    try:
        if msgtype == COMPRESSED_IMAGE:
            return compressed_msg_to_bgr(msg, min_long_side_px=min_long_side_px)
        return np.ascontiguousarray(image_msg_to_bgr(msg))
    except BadImageMessage as err:
        raise BagError(f"{msgtype} frame dropped ({err.reason}); {err}") from err


def decode_onto(canvas: np.ndarray, msg: Any, msgtype: str,
                min_long_side_px: int | None = None) -> None:
    """An image message letterboxed onto ``canvas`` ((S, S, 3) uint8 filled with the pad
    value, RGB): what :func:`decode_image` + the detector's letterbox would give
    (:func:`rp.model.preprocess.letterbox_into`), but a JPEG that lands on it unscaled is
    decoded straight into its rows (:func:`rp.image_decode.compressed_msg_to_rgb`,
    :func:`rp.model.preprocess.letterbox_slot`): no BGR image, colour conversion or copy.
    BagError naming the problem (the canvas may then hold part of the frame)."""
    try:
        if msgtype == COMPRESSED_IMAGE:
            image = compressed_msg_to_rgb(msg, min_long_side_px=min_long_side_px,
                                          out_for=lambda h, w: letterbox_slot(canvas, h, w))
        else:
            image = to_rgb(image_msg_to_bgr(msg))
    except BadImageMessage as err:
        raise BagError(f"{msgtype} frame dropped ({err.reason}); {err}") from err
    letterbox_into(canvas, image)


def _stamp(msg: Any, log_stamp_ns: int) -> int:
    hdr = getattr(msg, "header", None)
    s = stamp_to_ns(hdr.stamp) if hdr is not None else 0
    return s if s > 0 else log_stamp_ns


class FrameSource:
    """Iterate one topic of a bag as decoded frames; counts failures."""

    def __init__(self, reader: BagReader, info: TopicInfo, max_frames: int | None = None):
        self.reader = reader
        self.info = info
        self.max_frames = max_frames
        self.failed: Counter[str] = Counter()
        self.hit_max_frames = False

    def images(self, batch_size: int, min_long_side_px: int | None = None
               ) -> Iterator[tuple[list[int], list[np.ndarray]]]:
        """Batches ``(stamps_ns, bgr_images)`` in bag order (:func:`decode_image`)."""
        stamps: list[int] = []
        imgs: list[np.ndarray] = []
        n = 0
        for m in self.reader.messages([self.info.topic]):
            if self.max_frames is not None and n >= self.max_frames:
                self.hit_max_frames = True
                break
            try:
                imgs.append(decode_image(m.msg, m.msgtype, min_long_side_px))
            except BagError as err:
                self.failed[str(err).split(";")[0][:80]] += 1
                continue
            stamps.append(_stamp(m.msg, m.stamp_ns))
            n += 1
            if len(imgs) == batch_size:
                yield stamps, imgs
                stamps, imgs = [], []
        if imgs:
            yield stamps, imgs

    def detected(self, detect: Callable[[Any], Sequence[U]], batch_size: int,
                 min_long_side_px: int | None = None, workers: int = 2,
                 canvas: int | None = None,
                 then: Callable[[list[int], list[U]], Sequence[Any]] | None = None,
                 ) -> Iterator[tuple[list[int], list[Any]]]:
        """Batches ``(stamps_ns, detect(bgr_images))`` in bag order, each batch *decoded and
        detected in one of* ``workers`` *threads*: the frames, failures (:attr:`failed`) and
        ``max_frames`` of :meth:`images`, without its decode stage. With ``canvas`` (a
        letterbox side S), ``detect`` gets the batch as one (B, S, S, 3) uint8 RGB array of
        letterboxed frames instead (:func:`decode_onto`: JPEGs decoded straight into it).

        With ``then`` (e.g. tracking), the batches come as ``(stamps_ns, then(stamps_ns,
        detections))``: ``then`` runs once per batch with frames, **in bag order and never
        twice at once**, in the pool thread that completes the next batch in order (it also
        runs the batches after it that are ready; a thread whose batch is not next goes on
        with the next batch instead of waiting), so that on a machine with ``workers`` cores
        no third busy thread takes turns with the detection (the caller only reads the bag).
        An exception of ``then`` is re-raised in order and no later batch is passed to it.

        The bag is read in the calling thread (~0.04 ms a frame); a worker decodes its batch of
        ``batch_size`` messages (:func:`decode_image`) and runs ``detect`` on it, so a frame
        crosses one thread boundary each way instead of two (decode thread, detect thread) and
        is detected while its pixels are still in the worker's cache. At most ``workers + 1``
        batches are in flight; results come back in order, an exception of a worker is
        re-raised in order, and if the caller stops early the batches not started are
        cancelled and the running ones waited for. A batch whose messages fail to decode
        detects fewer images (:meth:`images` refills its batches instead); no message past
        what :meth:`images` reads is read, and none past ``max_frames`` frames is decoded
        (so ``then`` never sees a frame that is not yielded).
        """

        mine = threading.local()
        # the ordered `then` stage: batches detected, waiting for their turn; their results
        order = threading.Condition()
        ready: dict[int, tuple[list[int], list[U]]] = {}
        done: dict[int, tuple[bool, Any]] = {}  # index -> (ok, then's result or its error)
        state = {"next": 0, "busy": False, "broken": False}

        def run_then() -> None:
            """Pass every batch whose turn it is to ``then``, one at a time; returns when the
            next batch is not detected yet or another thread is already doing this."""
            assert then is not None
            while True:
                with order:
                    k = state["next"]
                    if state["busy"] or k not in ready:
                        return
                    state["busy"] = True
                    stamps, dets = ready.pop(k)
                    broken = state["broken"]
                res: tuple[bool, Any] = (False, None)
                try:
                    if not broken:
                        out = list(then(stamps, dets)) if stamps else []
                        if len(out) != len(stamps):
                            raise ValueError(f"then returned {len(out)} results for "
                                             f"{len(stamps)} frames; expected one a frame")
                        res = (True, out)
                except BaseException as err:  # noqa: BLE001 - re-raised in order
                    res = (False, err)
                with order:
                    if not res[0]:
                        state["broken"] = True
                    done[k] = res
                    state["next"] = k + 1
                    state["busy"] = False
                    order.notify_all()

        def work(index: int, batch: list[tuple[Any, str, int]]
                 ) -> tuple[list[int], list[Any], list[str]]:
            stamps: list[int] = []
            images: list[np.ndarray] = []
            failed: list[str] = []  # per message in order: "" decoded, else the reason
            canvases = None
            if canvas is not None:  # this thread's canvases, reused (page faults: quiet7)
                canvases = getattr(mine, "canvases", None)
                if canvases is None or len(canvases) < len(batch):
                    canvases = mine.canvases = np.empty((len(batch), canvas, canvas, 3),
                                                        np.uint8)
                canvases = canvases[:len(batch)]
                canvases[...] = PAD_VALUE
            for msg, msgtype, log_ns in batch:
                try:
                    if canvases is None:
                        images.append(decode_image(msg, msgtype, min_long_side_px))
                    else:
                        decode_onto(canvases[len(stamps)], msg, msgtype, min_long_side_px)
                except BagError as err:
                    failed.append(str(err).split(";")[0][:80])
                    if canvases is not None:  # the next frame goes onto a clean canvas
                        canvases[len(stamps)] = PAD_VALUE
                    continue
                failed.append("")
                stamps.append(_stamp(msg, log_ns))
            dets = list(detect(images if canvases is None else canvases[:len(stamps)])) \
                if stamps else []
            if then is not None:
                with order:
                    ready[index] = (stamps, dets)
                run_then()
            return stamps, dets, failed

        def then_result(index: int) -> list[Any]:
            with order:
                order.wait_for(lambda: index in done)
                ok, res = done.pop(index)
            if not ok:
                raise res if res is not None else RuntimeError("then stage stopped")
            return res

        reader = iter(self.reader.messages([self.info.topic]))
        limit = self.max_frames
        sent = bad = used = 0  # messages submitted, failures seen, frames yielded
        submitted = 0  # batches submitted (their index for the then stage)

        def next_batch() -> list[tuple[Any, str, int]]:
            nonlocal sent
            out: list[tuple[Any, str, int]] = []
            # read no further than max_frames decoded frames could need (failures in flight
            # are counted when they come back: the budget then grows)
            while len(out) < batch_size and (limit is None or sent - bad < limit):
                m = next(reader, None)
                if m is None:
                    break
                out.append((m.msg, m.msgtype, m.stamp_ns))
                sent += 1
            return out

        pending: collections.deque[tuple[int, Future[Any]]] = collections.deque()
        pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="decode-detect")
        try:
            while True:
                while len(pending) <= workers:
                    batch = next_batch()
                    if not batch:
                        break
                    pending.append((submitted, pool.submit(work, submitted, batch)))
                    submitted += 1
                if not pending:
                    break
                index, future = pending.popleft()
                stamps, dets, failed = future.result()
                if then is not None:
                    dets = then_result(index)
                k = 0
                out_s: list[int] = []
                out_d: list[Any] = []
                for reason in failed:
                    if limit is not None and used >= limit:
                        self.hit_max_frames = True
                        break
                    if reason:
                        self.failed[reason] += 1
                        bad += 1
                        continue
                    out_s.append(stamps[k])
                    out_d.append(dets[k])
                    k += 1
                    used += 1
                if out_s:
                    yield out_s, out_d
                if limit is not None and used >= limit:
                    if not self.hit_max_frames and (pending or next(reader, None) is not None):
                        self.hit_max_frames = True
                    return
        finally:
            with order:
                state["broken"] = True  # batches still running pass nothing more to `then`
            pool.shutdown(wait=True, cancel_futures=True)
            close = getattr(reader, "close", None)
            if callable(close):
                close()

    def image_at(self, stamp_ns: int) -> np.ndarray | None:
        """The decoded frame with this stamp (a second pass over the topic), or None."""
        for m in self.reader.messages([self.info.topic]):
            if _stamp(m.msg, m.stamp_ns) == stamp_ns:
                try:
                    return decode_image(m.msg, m.msgtype)
                except BagError:
                    return None
        return None

    def vehicle_states(self) -> Iterator[VehicleStateArray]:
        """Recorded ``VehicleStateArray`` JSON messages, in bag order."""
        if self.info.msgtype != STRING:
            raise BagError(f"topic {self.info.topic!r} has type {self.info.msgtype!r}; expected "
                           f"{STRING!r} holding VehicleStateArray JSON")
        n = 0
        for m in self.reader.messages([self.info.topic]):
            if self.max_frames is not None and n >= self.max_frames:
                self.hit_max_frames = True
                break
            try:
                arr = VehicleStateArray.from_json(m.msg.data)
            except MessageError as err:
                self.failed[f"VehicleStateArray JSON invalid at {err.path}"] += 1
                log.debug("bad vehicle_states message at %d: %s", m.stamp_ns, err)
                continue
            n += 1
            yield arr


class _Failed:
    def __init__(self, err: BaseException) -> None:
        self.err = err


def ordered_map(fn: Callable[[T], U], items: Iterable[T], workers: int,
                name: str = "detect") -> Iterator[U]:
    """``fn(item)`` for each of ``items`` in ``workers`` threads, yielded in input order, at
    most ``workers + 1`` calls in flight (the one being waited for and one queued per worker).

    For a GIL-releasing ``fn`` (inference): with one single-threaded onnxruntime session per
    call, two such calls use two cores better than one call on a two-thread session
    (``benchmarks/results/quiet3``). ``items`` is pulled in the consumer's thread. An exception
    of ``fn`` is re-raised in order; if the consumer stops early, the calls not started are
    cancelled and those running are waited for.
    """
    if workers <= 1:
        for x in items:
            yield fn(x)
        return
    pending: collections.deque[Future[U]] = collections.deque()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name)
    try:
        for x in items:
            pending.append(pool.submit(fn, x))
            if len(pending) > workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def prefetch(items: Iterable[T], depth: int = 2, name: str = "frame-prefetch") -> Iterator[T]:
    """Iterate ``items`` produced by a worker thread up to ``depth`` items ahead.

    Exceptions of the producer are re-raised in the consumer; if the consumer stops early the
    worker is told to stop and joined.
    """
    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(x: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(x, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for x in items:
                if not put(x):
                    return
        except BaseException as err:  # noqa: BLE001 - handed to the consumer
            put(_Failed(err))
        finally:  # a generator source (ordered_map) ends here, in the thread that ran it
            close = getattr(items, "close", None)
            if callable(close):
                close()
        put(_END)

    th = threading.Thread(target=work, name=name, daemon=True)
    th.start()
    try:
        while True:
            x = q.get()
            if x is _END:
                return
            if isinstance(x, _Failed):
                raise x.err
            yield x
    finally:
        stop.set()
        th.join()
