"""Fuzz benchmark: malformed image messages and mutated bags (issue 9's "Done when" counts).

Part 1, images: >= 10,000 malformed JPEG/PNG inputs (the sample bag's frames, damaged by
``rp.fuzzing.mutate_image_bytes``, header bombs of random sizes, random bytes) go through
``rp.image_decode.compressed_msg_to_bgr`` as the node calls it, in two configurations, each in a
fresh process (so peak RSS is its own): ``expected_size: calibration`` (the node default: the
calibrated 640 x 480) and ``expected_size: any`` (only ``max_image_pixels`` = 2^25). Counted:
exceptions other than ``BadImageMessage`` (must be 0), reasons, the slowest input, and peak RSS
against the process's normal RSS (after decoding the good frames).

Part 2, bags: mutated copies (truncation, 1-3 bit flips, up to 1 KiB of garbage, inside the data
section) of the sample run's bag in three storages -- MCAP with zstd chunks and MCAP
uncompressed (rewritten with the mcap library: chunk CRCs, indexes; 256 KiB chunks) and sqlite3
-- plus garbage in metadata.yaml, each through the real ``bag_tool`` entry (``run("info")`` and
``run("eval", ...)``, no figures), in process. ``eval`` uses a stand-in perception (it hashes the
frames it is given and reports no vehicles) instead of the network: bag damage never reaches the
model, and the real model would make 1,000 evals take an hour on this shared machine. Each run
is classified: traceback (must be 0), exit 1 with one line, exit 0 with warning(s), exit 0 silent
with output identical to the undamaged bag's, exit 0 silent but different (damage read in
silence: possible only where the format has no checksum). For MCAP, every frame of a chunk
wholly outside the damaged range must reach the perception. Duplicate warning lines are counted.

    nice -n 10 python benchmarks/bench_fuzz.py --images 10000 --bags 1000
    python benchmarks/bench_fuzz.py --images 600 --bags 30        # a quick look
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import multiprocessing as mp
import os
import resource
import shutil
import sys
import tempfile
import time
import traceback
import zlib
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "bags" / "sample"
TOPIC = "/camera/image_raw/compressed"


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# -- part 1: images -----------------------------------------------------------------------

def _sample_frames() -> list[bytes]:
    from roadside_perception.bag.reader import open_bag

    return [bytes(m.msg.data) for m in open_bag(SAMPLE / "bag").messages([TOPIC])]


def _image_inputs(frames: list[bytes], n: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``n`` malformed inputs, generated one at a time (a list would itself be 600 MB)."""
    from roadside_perception.fuzzing import jpeg_header_bomb, mutate_image_bytes, png_header_bomb

    rng = np.random.default_rng(seed)
    pngs = [cv2.imencode(".png", cv2.imdecode(np.frombuffer(f, np.uint8), cv2.IMREAD_COLOR))[1]
            .tobytes() for f in frames[:4]]
    for _ in range(n):
        r = rng.random()
        if r < 0.04:
            w, h = (int(v) for v in rng.integers(1, 65536, 2))
            bomb = png_header_bomb if rng.random() < 0.5 else jpeg_header_bomb
            yield "bomb", bomb(w, h)
        elif r < 0.08:
            yield "random", rng.bytes(int(rng.integers(0, 2000)))
        else:
            src = pngs[int(rng.integers(len(pngs)))] if r < 0.2 else frames[
                int(rng.integers(len(frames)))]
            data = src
            for _ in range(int(rng.integers(1, 4))):
                data = mutate_image_bytes(data, rng)
            yield "png" if r < 0.2 else "jpeg", data


def _node_perception() -> Any:
    """The detector node's Perception with the bundled default model (as the node builds it)."""
    import torch
    from roadside_perception.model_paths import find_default_model
    from roadside_perception.pipeline import build_perception

    torch.set_num_threads(1)
    model = find_default_model()
    if model is None:
        raise SystemExit("bench_fuzz --with-model: no default model in models/")
    return build_perception(model, site_id="bench", sensor_id="bench", frame_id="intersection")


def _image_worker(config: str, n: int, seed: int, with_model: bool, q: Any) -> None:
    from roadside_perception.image_decode import BadImageMessage, compressed_msg_to_bgr

    frames = _sample_frames()
    expected = (640, 480) if config == "calibration" else None
    perception = _node_perception() if with_model else None
    for i, f in enumerate(frames):                     # the normal working set
        image = compressed_msg_to_bgr(SimpleNamespace(format="jpeg", data=f),
                                      expected_size=expected)
        if perception is not None:
            perception.process(10**18 + i * 10**8, image)
    normal_mb = _rss_mb()
    peak_before = _peak_mb()
    reasons: Counter[str] = Counter()
    escaped: Counter[str] = Counter()
    slowest = (0.0, "")
    t_all = time.perf_counter()
    count = 0
    for i, (kind, data) in enumerate(_image_inputs(frames, n, seed)):
        count += 1
        fmt = ["", "jpeg", "png"][i % 3]
        t0 = time.perf_counter()
        try:
            compressed_msg_to_bgr(SimpleNamespace(format=fmt, data=data), expected_size=expected)
            reasons["decoded"] += 1
        except BadImageMessage as err:
            reasons[err.reason] += 1
        except Exception as err:  # noqa: BLE001 - what the benchmark counts
            escaped[f"{type(err).__name__}: {str(err)[:60]}"] += 1
        dt = time.perf_counter() - t0
        if dt > slowest[0]:
            slowest = (dt, f"{kind} {len(data)} B")
    q.put({"config": config, "with_model": with_model, "inputs": count,
           "escaped": dict(escaped), "reasons": dict(reasons), "slowest_s": slowest[0],
           "slowest_input": slowest[1],
           "total_s": time.perf_counter() - t_all, "normal_rss_mb": normal_mb,
           "peak_rss_mb": max(_peak_mb(), peak_before), "peak_before_mb": peak_before})


def bench_images(n: int, seed: int) -> list[dict[str, Any]]:
    ctx = mp.get_context("spawn")
    results = []
    for config, with_model in (("calibration", False), ("any", False), ("any", True)):
        q = ctx.Queue()
        p = ctx.Process(target=_image_worker, args=(config, n, seed, with_model, q))
        p.start()
        results.append(q.get())
        p.join()
    return results


# -- part 2: bags -------------------------------------------------------------------------

class StubPerception:
    """Checksums every frame it is given (CRC-32 of the pixels); reports no vehicles."""

    def __init__(self) -> None:
        self.seen: dict[int, str] = {}

    def process_batch(self, stamps: list[int], images: list[np.ndarray]) -> list[Any]:
        from roadside_msgs_py import Header, VehicleStateArray

        out = []
        for s, im in zip(stamps, images, strict=True):
            self.seen[int(s)] = zlib.crc32(np.ascontiguousarray(im).data)
            out.append(VehicleStateArray(header=Header(stamp_ns=int(s), frame_id="intersection"),
                                         site_id="x", sensor_id="y", vehicles=()))
        return out


def _cli(fn: Any) -> tuple[int | None, list[str], str]:
    """(exit code or None on an escaped exception, stderr lines, traceback text)."""
    err, out = io.StringIO(), io.StringIO()
    handler = logging.StreamHandler(err)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.WARNING)
    tb = ""
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = fn()
    except Exception:  # noqa: BLE001 - a traceback is what we count
        code, tb = None, traceback.format_exc()
    finally:
        root.removeHandler(handler)
    lines = [ln for ln in err.getvalue().splitlines()
             if ln.strip() and not ln.startswith("eval (model):")]     # progress, with timings
    return code, lines, tb


def _make_kinds(work: Path) -> dict[str, tuple[Path, Path]]:
    """kind -> (run directory, the file to damage)."""
    from roadside_perception.bag.reader import open_bag
    from roadside_perception.bag.writer import BagWriter
    from roadside_perception.fuzzing import rewrite_mcap

    kinds = {}
    for kind in ("mcap_zstd", "mcap_none", "sqlite3"):
        run = work / f"clean_{kind}"
        shutil.copytree(SAMPLE, run, ignore=shutil.ignore_patterns("bag"))
        (run / "bag").mkdir()
        if kind == "sqlite3":
            shutil.rmtree(run / "bag")
            src = open_bag(SAMPLE / "bag")
            with BagWriter(run / "bag", storage="sqlite3") as w:
                for info in src.topics().values():
                    w.add_topic(info.topic, info.msgtype)
                for m in src.messages():
                    w.write(m.topic, m.stamp_ns, m.msg)
            target = next((run / "bag").glob("*.db3"))
        else:
            shutil.copy(SAMPLE / "bag" / "metadata.yaml", run / "bag" / "metadata.yaml")
            target = run / "bag" / "bag.mcap"
            rewrite_mcap(SAMPLE / "bag", target, compression=kind.split("_")[1],
                         chunk_size=256 * 1024)
        kinds[kind] = (run, target)
    kinds["metadata"] = (kinds["mcap_zstd"][0], kinds["mcap_zstd"][0] / "bag" / "metadata.yaml")
    return kinds


def _run_case(run: Path, out: Path) -> dict[str, Any]:
    from roadside_perception.cli.bag_tool import run as bag_tool
    from roadside_perception.evaluation import offline

    stub = StubPerception()
    offline._build_perception = lambda *a, **k: stub  # the stand-in (see module doc)
    info = _cli(lambda: bag_tool("info", bag=run / "bag"))
    t0 = time.perf_counter()
    ev = _cli(lambda: bag_tool("eval", bag=run, out=out, model=Path("stand-in.pt"),
                               no_figures=True))
    return {"info": info, "eval": ev, "seen": stub.seen, "eval_s": time.perf_counter() - t0}


def _classify(res: tuple[int | None, list[str], str], same: bool) -> str:
    code, lines, _ = res
    if code is None:
        return "traceback"
    if code == 1:        # one error line (after any WARNING lines that led to it)
        errors = [ln for ln in lines if not ln.startswith("WARNING:")]
        return "exit1_one_line" if len(errors) == 1 else "exit1_several_lines"
    if code != 0:
        return f"exit{code}"
    if any(ln.startswith("WARNING:") for ln in lines):
        return "exit0_warned"
    return "exit0_silent_identical" if same else "exit0_silent_different"


def bench_bags(n: int, seed: int) -> dict[str, Any]:
    from roadside_perception.fuzzing import intact_messages, mcap_chunks, mutate_file

    rng = np.random.default_rng(seed)
    work = Path(tempfile.mkdtemp(prefix="bench_fuzz_"))
    try:
        kinds = _make_kinds(work)
        clean = {k: _run_case(run, work / "out_clean") for k, (run, _) in kinds.items()}
        stamp_of = {}          # log time -> header stamp of the image frames (clean bag)
        from roadside_perception.bag.reader import open_bag
        from roadside_perception.evaluation.frames import _stamp

        for m in open_bag(SAMPLE / "bag").messages([TOPIC]):
            stamp_of[m.stamp_ns] = _stamp(m.msg, m.stamp_ns)
        names = list(kinds)
        per_kind = {k: n // len(names) + (1 if i < n % len(names) else 0)
                    for i, k in enumerate(names)}
        stats: dict[str, Any] = {k: {"cases": 0, "info": Counter(), "eval": Counter(),
                                     "duplicate_warnings": 0, "intact_missed": 0,
                                     "intact_expected": 0, "frames_read": 0, "eval_s_max": 0.0}
                                 for k in names}
        examples: dict[str, str] = {}
        for kind in names:
            run, target = kinds[kind]
            data = target.read_bytes()
            chunks = mcap_chunks(target) if kind.startswith("mcap") else None
            lo, hi = (chunks[0][0], chunks[-1][1]) if chunks else (0, len(data))
            case = work / "case"
            for _ in range(per_kind[kind]):
                if case.exists():
                    shutil.rmtree(case)
                shutil.copytree(run, case)
                mut = mutate_file(data, rng, start=lo, end=hi)
                (case / target.relative_to(run)).write_bytes(mut.data)
                res = _run_case(case, work / "out")
                st = stats[kind]
                st["cases"] += 1
                st["eval_s_max"] = max(st["eval_s_max"], res["eval_s"])
                base = clean[kind]
                for which in ("info", "eval"):
                    same = (res[which][1] == base[which][1]) and (
                        which == "info" or res["seen"] == base["seen"])
                    label = _classify(res[which], same)
                    st[which][label] += 1
                    if label in ("traceback", "exit1_several_lines", "exit0_silent_different"):
                        detail = res[which][2][-300:] or res[which][1][-3:]
                        examples.setdefault(f"{kind}/{which}/{label}",
                                            f"{mut.description}: {detail}")
                    warn = [ln for ln in res[which][1] if ln.startswith("WARNING:")]
                    st["duplicate_warnings"] += len(warn) - len(set(warn))
                st["frames_read"] += len(res["seen"])
                if chunks is not None:
                    want = {stamp_of[t] for topic, t in intact_messages(chunks, mut.start, mut.end)
                            if topic == TOPIC}
                    st["intact_expected"] += len(want)
                    st["intact_missed"] += len(want - set(res["seen"]))
        for st in stats.values():
            st["info"], st["eval"] = dict(st["info"]), dict(st["eval"])
        return {"per_kind": stats, "examples": examples,
                "clean_frames": {k: len(v["seen"]) for k, v in clean.items()}}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=10_000)
    ap.add_argument("--bags", type=int, default=1_000)
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--json", type=Path, help="also write the results as JSON")
    args = ap.parse_args()
    print(f"bench_fuzz: load average {os.getloadavg()}, python {sys.version.split()[0]}, "
          f"opencv {cv2.__version__}", flush=True)
    t0 = time.time()
    images = bench_images(args.images, args.seed) if args.images else []
    for r in images:
        where = ("a process holding the node's Perception (default model, torch)"
                 if r["with_model"] else "a decoder-only process")
        print(f"\nimages, expected_size: {r['config']}, in {where}: {r['inputs']} inputs in "
              f"{r['total_s']:.1f} s")
        print(f"  exceptions other than BadImageMessage: {sum(r['escaped'].values())} "
              f"{r['escaped'] or ''}")
        print(f"  outcomes: {dict(sorted(r['reasons'].items()))}")
        print(f"  slowest input: {r['slowest_s'] * 1e3:.1f} ms ({r['slowest_input']})")
        print(f"  RSS: normal {r['normal_rss_mb']:.0f} MB, peak {r['peak_rss_mb']:.0f} MB "
              f"({r['peak_rss_mb'] / r['normal_rss_mb']:.2f}x)")
    bags = bench_bags(args.bags, args.seed) if args.bags else {}
    if bags:
        print(f"\nbags: clean frames read per kind {bags['clean_frames']}")
        for kind, st in bags["per_kind"].items():
            intact = (f", intact frames outside the damage read: "
                      f"{st['intact_expected'] - st['intact_missed']}/{st['intact_expected']}"
                      if st["intact_expected"] else "")
            print(f"  {kind}: {st['cases']} mutated bags{intact}")
            print(f"    info: {dict(sorted(st['info'].items()))}")
            print(f"    eval: {dict(sorted(st['eval'].items()))}")
            print(f"    duplicate warning lines: {st['duplicate_warnings']}, slowest eval "
                  f"{st['eval_s_max']:.2f} s")
        for k, v in bags["examples"].items():
            print(f"  example {k}: {v}")
    print(f"\ntotal {time.time() - t0:.0f} s, load average {os.getloadavg()}")
    if args.json:
        args.json.write_text(json.dumps({"images": images, "bags": bags}, indent=2, default=str))


if __name__ == "__main__":
    main()
