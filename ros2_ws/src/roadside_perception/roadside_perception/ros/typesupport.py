"""ROS 2 type names -> rclpy message classes (what rosidl_runtime_py.get_message does).

``"sensor_msgs/msg/Image"`` (or ``"sensor_msgs/Image"``) -> ``sensor_msgs.msg.Image``. Only
installed interface packages resolve; anything else is a :class:`BagError` naming the type.
"""

from __future__ import annotations

import importlib
from typing import Any

from ..errors import BagError


def message_class(msgtype: str) -> Any:
    parts = msgtype.split("/")
    if len(parts) == 2:
        package, sub, name = parts[0], "msg", parts[1]
    elif len(parts) == 3:
        package, sub, name = parts
    else:
        raise BagError(f"message type {msgtype!r} is malformed; expected 'pkg/msg/Name'")
    try:
        module = importlib.import_module(f"{package}.{sub}")
        cls = getattr(module, name)
    except (ImportError, AttributeError) as err:
        raise BagError(f"message type {msgtype!r}: no Python interface {package}.{sub}.{name} "
                       "is installed (source the workspace providing it)") from err
    if not hasattr(cls, "_TYPE_SUPPORT") and not hasattr(type(cls), "_TYPE_SUPPORT"):
        raise BagError(f"message type {msgtype!r} resolved to {cls!r}, not a ROS message class")
    return cls
