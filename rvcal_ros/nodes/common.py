"""What every rvcal node shares: QoS profiles, parameter declaration, the main loop."""
from __future__ import annotations

import sys
import threading
from typing import Any, Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import (ExternalShutdownException, MultiThreadedExecutor,
                              SingleThreadedExecutor)
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor

from ..errors import RvcalError

# Captures, events and results: reliable + transient_local, deep enough for a session,
# so a node started late still gets every pose and the last result.
LATCHED_DEPTH = 10000
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LATCHED_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_RESULT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Joint states: the sensor stream. Reliable (as robot_state_publisher and most drivers
# publish), volatile, a deep queue so that a 1 kHz stream is not dropped by a busy node.
QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
QOS_STATUS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

NAMESPACE = 'rvcal'


def declare(node: Node, name: str, default: Any, description: str,
            check: Callable[[Any], bool] | None = None, why: str = '') -> Any:
    """Declare a parameter with a description; validate its value (exit 2 when bad).

    A float parameter also accepts an integer (``-p still_window_s:=1``).
    """
    is_float = isinstance(default, float)
    try:
        node.declare_parameter(name, default, ParameterDescriptor(
            description=description, dynamic_typing=is_float))
    except InvalidParameterTypeException as exc:
        raise ParameterError(f'parameter {name}: wrong type ({exc})') from None
    value = node.get_parameter(name).value
    if is_float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'parameter {name}={value!r} is invalid: a number expected')
        value = float(value)
    if check is not None and not check(value):
        raise ParameterError(f'parameter {name}={value!r} is invalid: {why or description}')
    return value


class ParameterError(RvcalError):
    pass


def _spin_aside(node: Node) -> None:
    """Spin a helper node on its own single-threaded executor until shutdown."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException, RCLError):
        pass


def run(node_factory: Callable[[], Node], args: list[str] | None = None,
        threads: int = 2) -> int:
    """rclpy main loop: clean shutdown on SIGINT/SIGTERM (node.close() in finally).

    The node is spun by a MultiThreadedExecutor. Nodes in its optional ``side_nodes``
    attribute each get a SingleThreadedExecutor in a thread of their own: the way to take
    a kHz stream (rclpy's MultiThreadedExecutor costs ~1 ms of CPU per callback there).
    """
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    try:
        node = node_factory()
        for side in getattr(node, 'side_nodes', ()):
            threading.Thread(target=_spin_aside, args=(side,), daemon=True,
                             name=f'spin {side.get_name()}').start()
        executor = MultiThreadedExecutor(num_threads=threads)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # a signal shut the context down while the executor built its wait set
        if rclpy.ok():
            raise
    except RvcalError as e:
        print(f'{getattr(node, "get_name", lambda: "rvcal")()}: error: {e}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            for side in getattr(node, 'side_nodes', ()):
                side.destroy_node()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
