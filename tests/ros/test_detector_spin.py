"""The detector's spin loop and a signal's shutdown race (``rp.ros.detector_node.spin``).

SIGINT / SIGTERM shut the rclpy context down asynchronously. When the signal lands after the
executor's loop checked ``context.ok()`` and before it builds its wait set, rclpy raises
``RCLError`` ("the given context is not valid") rather than ``ExternalShutdownException``; the
node must then exit 0 like any requested stop (a `detector` process exited 1 this way in a full
suite run). The race is made deterministic here: the executor's first ``spin_once`` shuts the
context down and then runs rclpy's real ``spin_once``, which raises rclpy's real error.
"""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from roadside_perception.ros.detector_node import spin


class _ShutdownInsideSpin(SingleThreadedExecutor):
    """Shuts its context down inside the first spin_once, as a signal between ok() and the
    wait set would (optionally not: ``shutdown=False`` raises a genuine error instead)."""

    def __init__(self, context: Context, shutdown: bool = True) -> None:
        super().__init__(context=context)
        self._ctx = context
        self._shutdown = shutdown

    def spin_once(self, timeout_sec: float | None = None) -> None:
        if self._shutdown:
            rclpy.shutdown(context=self._ctx)
            super().spin_once(timeout_sec=timeout_sec)
        else:
            raise RuntimeError("a real failure while the context is valid")


def _context() -> Context:
    ctx = Context()
    rclpy.init(context=ctx)
    return ctx


def test_rclpys_own_error_on_a_shut_down_context_is_what_the_race_raises() -> None:
    """The premise: rclpy's spin_once on a context shut down mid-loop raises RCLError (not
    ExternalShutdownException), so a plain ``executor.spin()`` lets it escape."""
    ctx = _context()
    ex = _ShutdownInsideSpin(ctx)
    node = rclpy.create_node("spin_race_premise", context=ctx)
    ex.add_node(node)
    try:
        with pytest.raises(Exception, match="context is not valid"):
            ex.spin()
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_spin_returns_when_the_context_was_shut_down_mid_loop() -> None:
    ctx = _context()
    ex = _ShutdownInsideSpin(ctx)
    node = rclpy.create_node("spin_race", context=ctx)
    ex.add_node(node)
    try:
        spin(ex)  # returns: the stop was requested
        assert not ctx.ok()
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_spin_raises_an_error_while_the_context_is_valid() -> None:
    ctx = _context()
    ex = _ShutdownInsideSpin(ctx, shutdown=False)
    node = rclpy.create_node("spin_error", context=ctx)
    ex.add_node(node)
    try:
        with pytest.raises(RuntimeError, match="real failure"):
            spin(ex)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
