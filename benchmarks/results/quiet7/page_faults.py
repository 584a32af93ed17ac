"""Issue 13, quiet7: minor page faults and CPU per frame of bare batched detection.

Two batches of 8 at once on single-threaded onnxruntime sessions (the evaluation's plan), four
passes over s1_r5's 200 frames in one process. Run from the repository root after
``source env.sh``, with this checkout and with an older one first on ``PYTHONPATH``
(``page_faults.log``)::

    python benchmarks/results/quiet7/page_faults.py
"""

import os
import resource
import time
from pathlib import Path

from roadside_perception.bag.reader import open_bag
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic, ordered_map

det = GroundPlaneDetector(Path("models/default.pt"), num_threads=1)
reader = open_bag(Path("/tmp/w13/s1_r5/bag"))
src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), 200)
images = [im for _, ims in src.images(8) for im in ims]
det.detect(images[:8])
for k in range(4):
    f0, c0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.process_time()
    for _ in ordered_map(det.detect, (images[i:i + 8] for i in range(0, 200, 8)), 2):
        pass
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    print(os.environ.get("MALLOC_MMAP_THRESHOLD_", "default"), "pass", k,
          f"minflt/frame {faults / 200:.0f}",
          f"core-ms/frame {(time.process_time() - c0) * 1e3 / 200:.2f}")
