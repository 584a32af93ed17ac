"""Several cameras in one process: one detector node per namespace, one executor (composition).

    ros2 run roadside_perception detectors --namespaces cam_north cam_south \\
        --ros-args --params-file cameras.yaml

``cameras.yaml`` gives each node its parameters by fully qualified name, e.g.::

    /cam_north/detector:
      ros__parameters: {model_path: /data/north.pt, num_threads: 1}
    /cam_south/detector:
      ros__parameters: {model_path: /data/south.pt, num_threads: 1}

Each node is exactly the ``detector`` node (its own subscriptions, worker thread, tracker,
``/diagnostics`` entry); they share one process, one DDS participant and one
executor (node parameter ``executor``, the same for all) whose callbacks only hand frames to
the workers. Compared with one
process per camera (``multi_camera.launch.py``) this saves the per-process memory (Python, torch,
onnxruntime, DDS) and keeps onnxruntime's pools from oversubscribing the cores when each node
sets ``num_threads: 1`` (``benchmarks/results/bench_node_cameras.md``).
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.utilities import remove_ros_args

from ..errors import ConfigError, RoadsideError
from .detector_node import DetectorNode, freeze_startup_heap, make_executor, spin


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="detectors", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--namespaces", nargs="+", required=True,
                   help="one namespace per camera (its image_raw[/compressed] and outputs)")
    return p


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run roadside_perception detectors``; exit 1 on bad configuration."""
    argv = sys.argv if args is None else args
    opts = build_parser().parse_args([a for a in remove_ros_args(argv)[1:] if a != "--"])
    if len(set(opts.namespaces)) != len(opts.namespaces):
        print(f"detectors: repeated namespace in {opts.namespaces}; expected one per camera",
              file=sys.stderr)
        return 1
    rclpy.init(args=argv)
    nodes: list[DetectorNode] = []
    executor: Executor | None = None
    try:
        for ns in opts.namespaces:
            nodes.append(DetectorNode(namespace=ns))
        kinds = sorted({n.config.executor for n in nodes})
        if len(kinds) > 1:
            raise ConfigError(f"parameter 'executor': the nodes of one process share one "
                              f"executor; got {kinds} (give every node the same)")
        executor = make_executor(kinds[0])
        for node in nodes:
            executor.add_node(node)
        freeze_startup_heap()
        spin(executor)
    except RoadsideError as err:
        print(f"detectors: {err}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
