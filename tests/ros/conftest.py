"""rclpy fixtures: every test owns its own Context (never the global one), shut down after it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed")

from rclpy.context import Context  # noqa: E402
from ros_helpers import FakePerception, RosHarness  # noqa: E402


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    """A fresh rclpy Context + executor + probe node, shut down at teardown."""
    ctx = Context()
    ctx.init()
    harness = RosHarness(ctx)
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def fake_perception() -> FakePerception:
    return FakePerception()
