"""Road-user classes end to end on a real rclpy graph: the real Perception (real tracker) with
a detector that reports a car and a pedestrian; the class reaches the JSON states, the
PoseArray holds the car only, the markers are coloured by class."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from roadside_msgs_py import ObjectClass, VehicleStateArray
from roadside_perception.detection import Detection
from roadside_perception.pipeline import Perception
from roadside_perception.ros.detector_node import DetectorNode
from roadside_perception.ros.markers import CLASS_COLORS
from roadside_perception.tracking import build_tracker
from ros_helpers import RosHarness, bgr_frame, image_msg
from sensor_msgs.msg import Image
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

STEP_NS = 100_000_000


class CarAndPedestrian:
    """A car driving East at 8 m/s and a pedestrian walking North at 1.4 m/s, 6 m apart."""

    def __init__(self) -> None:
        self.frame = 0

    def detect(self, images: list[np.ndarray]) -> list[list[Detection]]:
        out = []
        for _ in images:
            t = 0.1 * self.frame
            self.frame += 1
            out.append([Detection(-10.0 + 8.0 * t, 0.0, 1.8, 4.5, 0.0, 0.9),
                        Detection(0.0, -6.0 + 1.4 * t, 0.5, 0.5, 2.0, 0.8,
                                  object_class="pedestrian", class_score=0.9)])
        return out


def test_class_reaches_json_posearray_and_markers(ros: RosHarness) -> None:
    perception = Perception(CarAndPedestrian(), build_tracker(), "test-site", "cam0")
    node = DetectorNode(perception=perception, context=ros.ctx, namespace="cam0",
                        parameter_overrides=[Parameter("qos_reliability", value="reliable"),
                                             Parameter("qos_depth", value=10)])
    ros.add_node(node)
    poses = ros.collect(PoseArray, "/cam0/vehicles")
    states = ros.collect(String, "/cam0/vehicle_states")
    markers = ros.collect(MarkerArray, "/cam0/vehicle_markers")
    pub = ros.publisher(Image, "/cam0/image_raw")
    ros.wait_matched(pub)
    stamp = 1_700_000_000_000_000_000
    for k in range(10):
        n_before = len(states)
        pub.publish(image_msg(bgr_frame(7, 1, 40), stamp + k * STEP_NS))
        assert ros.spin_until(lambda n=n_before: len(states) > n)
    last = VehicleStateArray.from_json(states[-1].data)
    by_class = {v.object_class: v for v in last.vehicles}
    assert set(by_class) == {ObjectClass.CAR, ObjectClass.PEDESTRIAN}
    ped = by_class[ObjectClass.PEDESTRIAN]
    assert abs(ped.vy_mps - 1.4) < 0.3 and abs(ped.x_m) < 0.2
    assert abs(ped.yaw_rad - np.pi / 2) < 0.2   # walking direction, not the detector's 2.0 rad
    assert ros.spin_until(lambda: len(poses) >= 10 and len(markers) >= 10)
    car = by_class[ObjectClass.CAR]
    assert [(round(p.position.x, 6), round(p.position.y, 6)) for p in poses[-1].poses] == \
        [(round(car.x_m, 6), round(car.y_m, 6))]
    foot = {m.id: m for m in markers[-1].markers if m.ns == "footprint"}
    colour = foot[ped.track_id].color
    assert (colour.r, colour.g, colour.b) == \
        tuple(np.float32(c) for c in CLASS_COLORS["pedestrian"])
    assert foot[car.track_id].color.b == np.float32(CLASS_COLORS["car"][2])
    text = {m.id: m.text for m in markers[-1].markers if m.ns == "id"}
    assert "pedestrian" in text[ped.track_id]
