"""rclpy fixtures: every test owns its own Context (never the global one), shut down after it.

Skips: on a user's machine without rclpy the whole ROS suite is skipped (with the reason). With
``CI`` set (``CI=true``, as ``.ci/run`` and CI services do) nothing of this suite may skip: a
missing rclpy is an ImportError, and any test or module of ``tests/ros`` that skips is reported
as a failure naming the skip's reason (:func:`pytest_runtest_makereport`,
:func:`pytest_make_collect_report`). Project modules are imported plainly everywhere, so an
ImportError in one fails the run instead of skipping it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import pytest

CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")

if CI:
    import rclpy  # noqa: F401  (CI: a missing rclpy fails the run, it is never skipped)
else:
    pytest.importorskip("rclpy", reason="rclpy is not installed (with CI=true: a failure)")

from rclpy.context import Context  # noqa: E402
from ros_helpers import FakePerception, RosHarness  # noqa: E402


def _as_failure(report: Any) -> None:
    """Turn a skipped report into a failure that names the skip's reason."""
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
    report.outcome = "failed"
    report.longrepr = f"CI=true: a skip in the ROS suite is a failure (skip reason: {reason})"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]
                              ) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if CI and report.skipped and not hasattr(report, "wasxfail"):
        _as_failure(report)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if CI and report.skipped:  # a module-level pytest.skip / importorskip
        _as_failure(report)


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
