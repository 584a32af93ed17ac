"""ament_python package: roadside_perception."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "roadside_perception"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["py.typed", "synth/sites/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="roadside-perception maintainers",
    maintainer_email="maintainers@roadside-perception.org",
    description="Monocular roadside perception on the intersection ground plane.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # ROS nodes (import rclpy)
            f"detector = {PACKAGE}.ros.detector_node:main",
            f"detectors = {PACKAGE}.ros.multi_detector:main",
            f"v2i_consumer = {PACKAGE}.ros.v2i_consumer:main",
            # offline tools (ROS-free; bag_tool play/record start rclpy on demand)
            f"synth = {PACKAGE}.cli.synth:main",
            f"calibrate = {PACKAGE}.cli.calibrate:main",
            f"make_dataset = {PACKAGE}.cli.make_dataset:main",
            f"train = {PACKAGE}.cli.train:main",
            f"freeze_study = {PACKAGE}.cli.freeze_study:main",
            f"bag_tool = {PACKAGE}.cli.bag_tool:main",
            f"evaluate_model = {PACKAGE}.cli.evaluate_model:main",
            f"uav_extract = {PACKAGE}.cli.uav_extract:main",
        ],
    },
)
