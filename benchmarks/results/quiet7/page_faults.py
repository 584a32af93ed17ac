# issue 13, quiet7: minor page faults and CPU per frame of bare batched detection (2 batches at once), four passes
# in one process; run with this checkout and with an older one on PYTHONPATH (see page_faults.log)
import resource, time, os, sys
from pathlib import Path
from roadside_perception.bag.reader import open_bag
from roadside_perception.detector import GroundPlaneDetector
from roadside_perception.evaluation.frames import IMAGE_TYPES, FrameSource, find_topic, ordered_map
det = GroundPlaneDetector(Path('models/default.pt'), num_threads=1)
r = open_bag(Path('/tmp/w13/s1_r5/bag')); src = FrameSource(r, find_topic(r, None, IMAGE_TYPES, 'image'), 200)
images = [im for _, ims in src.images(8) for im in ims]
det.detect(images[:8])
for k in range(4):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt; c0 = time.process_time()
    for _ in ordered_map(det.detect, (images[i:i+8] for i in range(0, 200, 8)), 2): pass
    print(os.environ.get('MALLOC_MMAP_THRESHOLD_','default'), 'pass', k, 'minflt/frame %.0f' % ((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)/200), 'core-ms/frame %.2f' % ((time.process_time()-c0)*1e3/200))
