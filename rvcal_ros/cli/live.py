"""
``rvcal capture | discard | reset``, and ``rvcal calibrate`` without a session.

Thin clients of the live nodes' services, for a venv that has no ``ros2`` command: each
calls one std_srvs/Trigger service of a running recorder or calibrator (``/rvcal/capture``,
``/rvcal/discard_last``, ``/rvcal/reset``, ``/rvcal/calibrate``; ``--service`` for another
name) in the domain of ``ROS_DOMAIN_ID``, as ``ros2 service call /rvcal/capture
std_srvs/srv/Trigger`` would, and prints the node's reply on one line.

Exit codes: 0 the node did it (its message on stdout); 3 the node refused (its reason on
stderr: the arm moved, too few poses ...); 4 no node answered within ``--timeout`` (not
running, another ROS_DOMAIN_ID, another namespace); 2 bad arguments.
"""
from __future__ import annotations

import os
import sys
import time

from ..errors import RvcalError

EXIT_REFUSED = 3
EXIT_NO_ANSWER = 4
DISCOVERY_S = 10.0      # how long to look for the service (discovery takes 0.1-3 s)
# command -> (service under the rvcal namespace, default timeout s, what it does)
SERVICES = {
    'capture': ('capture', 30.0, 'capture the pose the arm holds now (the recorder refuses '
                'while it moves)'),
    'discard': ('discard_last', 10.0, 'discard the last captured pose'),
    'reset': ('reset', 10.0, 'finish the session (its log keeps the captured poses) and '
              'start a new one'),
    'calibrate': ('calibrate', 120.0, 'calibrate from the captured poses'),
}


class LiveError(RvcalError):
    """The live clients cannot run (no rclpy): one line, exit 2."""


def call_trigger(service: str, timeout: float) -> tuple[bool | None, str]:
    """
    Call a std_srvs/Trigger service once; return (success, message).

    ``success`` is None when no server was found within :data:`DISCOVERY_S` seconds (at
    most ``timeout``) or none replied within ``timeout``; the message then says so.
    """
    try:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_srvs.srv import Trigger
    except ImportError as exc:
        raise LiveError(f'the live clients need ROS 2 (rclpy, std_srvs): {exc}') from None
    domain = os.environ.get('ROS_DOMAIN_ID', '0')
    start = time.monotonic()
    deadline = start + timeout
    found_by = start + min(DISCOVERY_S, timeout)
    context = Context()
    rclpy.init(args=[], context=context)
    node = executor = None
    try:
        node = Node(f'rvcal_cli_{os.getpid()}', context=context, enable_rosout=False,
                    start_parameter_services=False)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        client = node.create_client(Trigger, service)
        while not client.service_is_ready():
            left = found_by - time.monotonic()
            if left <= 0:
                return None, (f'no {service} service found within '
                              f'{found_by - start:g} s (is the node running, with '
                              f'ROS_DOMAIN_ID={domain}?)')
            executor.spin_once(timeout_sec=min(left, 0.1))
        future = client.call_async(Trigger.Request())
        while not future.done():
            left = deadline - time.monotonic()
            if left <= 0:
                return None, f'{service}: no reply within {timeout:g} s'
            executor.spin_once(timeout_sec=min(left, 0.1))
        reply = future.result()
        return bool(reply.success), ' '.join(str(reply.message).split())
    finally:
        # the executor first: its guard conditions belong to the context, and an executor
        # left to the garbage collector after the context is gone prints a traceback
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


def run_client(command: str, service: str, timeout: float) -> int:
    """Call ``service`` for ``rvcal <command>``; print one line; return the exit code."""
    if not timeout > 0:
        raise LiveError('--timeout must be positive (seconds)')
    ok, message = call_trigger(service, timeout)
    if ok is None:
        print(f'rvcal {command}: error: {message}', file=sys.stderr)
        return EXIT_NO_ANSWER
    if not ok:
        print(f'rvcal {command}: refused: {message}', file=sys.stderr)
        return EXIT_REFUSED
    print(message)
    return 0


def add_client_args(parser, command: str, group_title: str | None = None) -> None:
    """Add ``--service`` and ``--timeout`` for ``rvcal <command>``'s live call."""
    name, timeout, _ = SERVICES[command]
    g = parser.add_argument_group(group_title) if group_title else parser
    g.add_argument('--service', default=f'/rvcal/{name}',
                   help='the std_srvs/Trigger service to call (default: %(default)s)')
    g.add_argument('--timeout', type=float, default=timeout, metavar='S',
                   help='give up after S seconds without a reply (exit 4; the service '
                        f'itself is looked for {DISCOVERY_S:g} s at most) (default: '
                        '%(default)g)')


def _handler(command: str):
    def handle(args) -> int:
        return run_client(command, args.service, args.timeout)
    return handle


def register(subparsers) -> None:
    for command in ('capture', 'discard', 'reset'):
        _, _, what = SERVICES[command]
        p = subparsers.add_parser(
            command, help=f'live: {what}',
            description=f'Ask the running recorder to {what}: a thin client of its '
                        f'std_srvs/Trigger service, one line out. Exit 0 done, 3 refused '
                        f'(the reason on stderr), 4 no answer within --timeout.')
        add_client_args(p, command)
        p.set_defaults(func=_handler(command))
