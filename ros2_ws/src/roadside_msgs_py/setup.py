"""ament_python package: roadside_msgs_py (pure-Python vehicle-state messages)."""

from setuptools import find_packages, setup

PACKAGE = "roadside_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["*.json", "py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="roadside-perception maintainers",
    maintainer_email="maintainers@roadside-perception.org",
    description="Vehicle-state messages (dataclasses + versioned JSON) for V2I consumers.",
    license="Apache-2.0",
)
