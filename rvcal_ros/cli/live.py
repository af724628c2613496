"""
The live clients: capture, discard, reset, calibrate without a session, param, status.

More in docs/modules.md, ``rvcal_ros/cli/live.py``.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time

from ..errors import UsageError

EXIT_REFUSED = 3
EXIT_NO_ANSWER = 4
DISCOVERY_S = 10.0      # how long to look for the service (discovery takes 0.1-3 s)
NAMESPACE = 'rvcal'     # the client's namespace: the nodes' (nodes/common.py)
# command -> (service under the rvcal namespace, default timeout s, what it does)
SERVICES = {
    'capture': ('capture', 30.0, 'capture the pose the arm holds now (the recorder refuses '
                'while it moves)'),
    'discard': ('discard_last', 10.0, 'discard the last captured pose'),
    'reset': ('reset', 10.0, 'finish the session (its log keeps the captured poses) and '
              'start a new one'),
    'calibrate': ('calibrate', 120.0, 'calibrate from the captured poses'),
}
LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
STATUS_PERIOD_S = 1.1   # the nodes publish their status every second


class NoAnswer(Exception):
    """No node answered in time (exit 4); the message says what was looked for."""


@contextlib.contextmanager
def client_node(ros_args=()):
    """
    Yield (node, executor): a client node in a context of its own, in the rvcal namespace.

    ``ros_args``: ``['--ros-args', ...]`` as given on the command line (remaps, ``__ns``);
    rcl refuses a malformed one (UsageError, exit 2).
    """
    try:
        import rclpy
        from ..nodes.common import RCLError
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
    except ImportError as exc:
        raise UsageError(f'the live clients need ROS 2 (rclpy, std_srvs): {exc}') from None
    context = Context()
    try:
        rclpy.init(args=['rvcal', *ros_args], context=context)
    except RCLError as exc:
        raise UsageError(f'--ros-args: {str(exc).split(", at ")[0]}') from None
    node = executor = None
    try:
        node = Node(f'rvcal_cli_{os.getpid()}', namespace=NAMESPACE, context=context,
                    enable_rosout=False, start_parameter_services=False)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        yield node, executor
    finally:
        # the executor first: its guard conditions belong to the context, and an executor
        # left to the garbage collector after the context is gone prints a traceback
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


def _domain() -> str:
    return os.environ.get('ROS_DOMAIN_ID', '0')


def _spin_until(executor, done, deadline: float) -> bool:
    while not done():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        executor.spin_once(timeout_sec=min(left, 0.1))
    return True


def _call(node, executor, client, request, timeout: float, what: str):
    """Wait for the server (DISCOVERY_S at most), call once, return the reply (NoAnswer)."""
    start = time.monotonic()
    found_by = start + min(DISCOVERY_S, timeout)
    if not _spin_until(executor, client.service_is_ready, found_by):
        raise NoAnswer(f'no {what} found within {found_by - start:g} s (is the node '
                       f'running, with ROS_DOMAIN_ID={_domain()}?)')
    future = client.call_async(request)
    if not _spin_until(executor, future.done, start + timeout):
        raise NoAnswer(f'{node.resolve_service_name(client.srv_name)}: no reply within '
                       f'{timeout:g} s')
    return future.result()


def call_trigger(service: str | None, timeout: float, ros_args=(),
                 default: str = 'capture') -> tuple[bool | None, str]:
    """
    Call a std_srvs/Trigger service once; return (success, message).

    ``service``: its name (relative ones are in the client's namespace, ``/rvcal``);
    None: ``default``. ``success`` is None when no server was found within
    :data:`DISCOVERY_S` seconds (at most ``timeout``) or none replied within ``timeout``;
    the message then says so.
    """
    with client_node(ros_args) as (node, executor):
        from std_srvs.srv import Trigger
        client = node.create_client(Trigger, service or default)
        try:
            reply = _call(node, executor, client, Trigger.Request(), timeout,
                          f'{node.resolve_service_name(client.srv_name)} service')
        except NoAnswer as e:
            return None, str(e)
        return bool(reply.success), ' '.join(str(reply.message).split())


def run_client(command: str, service: str | None, timeout: float, ros_args=()) -> int:
    """Call ``service`` for ``rvcal <command>``; print one line; return the exit code."""
    if not timeout > 0:
        raise UsageError('--timeout must be positive (seconds)')
    ok, message = call_trigger(service, timeout, ros_args, default=SERVICES[command][0])
    if ok is None:
        print(f'rvcal {command}: error: {message}', file=sys.stderr)
        return EXIT_NO_ANSWER
    if not ok:
        print(f'rvcal {command}: refused: {message}', file=sys.stderr)
        return EXIT_REFUSED
    print(message)
    return 0


# ============================================================================ rvcal param
def node_fqn(node, name: str) -> str:
    """Return the fully qualified name of node ``name`` (a relative one: in our namespace)."""
    if name.startswith('/'):
        return name.rstrip('/') or '/'
    ns = node.get_namespace().rstrip('/')
    return f'{ns}/{name}'


def _value_text(value) -> str:
    """Return a parameter value as it would be written in a params file (YAML flow)."""
    import yaml
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        value = [v for v in (value.tolist() if hasattr(value, 'tolist') else value)]
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix(
        '\n...').strip()


def parse_value(text: str, current):
    """
    Return VALUE as the parameter's type: a string parameter takes the text as it is.

    Otherwise as ``ros2 param set`` reads it (YAML: ``0.5``, ``true``, ``[1.0, 2.0]``),
    an integer given to a double parameter made a double. The node judges the value.
    """
    import yaml
    if isinstance(current, str):
        return text
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text                     # the node says what it expects
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, list) and value and all(isinstance(v, int) for v in value) and \
            isinstance(current, list) and current and isinstance(current[0], float):
        return [float(v) for v in value]
    return value


def param(action: str, node_name: str, name: str, value: str | None, timeout: float,
          ros_args=()) -> tuple[int, str]:
    """Get or set one parameter of a running node; return (exit code, the line to print)."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter, parameter_value_to_python
    with client_node(ros_args) as (node, executor):
        fqn = node_fqn(node, node_name)
        get = node.create_client(GetParameters, f'{fqn}/get_parameters')
        try:
            reply = _call(node, executor, get, GetParameters.Request(names=[name]), timeout,
                          f'node {fqn} (no {fqn}/get_parameters service)')
        except NoAnswer as e:
            return EXIT_NO_ANSWER, str(e)
        got = reply.values[0] if reply.values else None
        if got is None or got.type == ParameterType.PARAMETER_NOT_SET:
            return EXIT_REFUSED, f'{fqn} has no parameter {name!r}'
        current = parameter_value_to_python(got)
        if action == 'get':
            return 0, _value_text(current)
        new = parse_value(value, current)
        try:
            msg = Parameter(name, value=new).to_parameter_msg()
        except (TypeError, ValueError) as e:
            return EXIT_REFUSED, f'{name}: {value!r} is not a parameter value ({e})'
        setter = node.create_client(SetParameters, f'{fqn}/set_parameters')
        try:
            result = _call(node, executor, setter, SetParameters.Request(parameters=[msg]),
                           timeout, f'{fqn}/set_parameters service').results[0]
        except NoAnswer as e:
            return EXIT_NO_ANSWER, str(e)
        if not result.successful:
            return EXIT_REFUSED, ' '.join((result.reason or 'no reason given').split())
        return 0, f'{fqn}: {name} = {_value_text(new)}'


def cmd_param(args) -> int:
    if not args.timeout > 0:
        raise UsageError('--timeout must be positive (seconds)')
    if args.action == 'set' and args.value is None:
        raise UsageError('param set needs a VALUE: rvcal param set NODE NAME VALUE')
    if args.action == 'get' and args.value is not None:
        raise UsageError(f'param get takes no VALUE (got {args.value!r})')
    code, line = param(args.action, args.node, args.name, args.value, args.timeout,
                       args.ros_args)
    if code == 0:
        print(line)
    elif code == EXIT_REFUSED:
        print(f'rvcal param {args.action}: refused: {line}', file=sys.stderr)
    else:
        print(f'rvcal param {args.action}: error: {line}', file=sys.stderr)
    return code


# ============================================================================ rvcal status
def status_lines(status) -> list[str]:
    """Return a DiagnosticStatus as text: ``NAME [LEVEL]: message``, then ``  key: value``."""
    level = LEVELS.get(int.from_bytes(bytes(status.level), 'little') if isinstance(
        status.level, (bytes, bytearray)) else int(status.level), str(status.level))
    return [f'{status.name} [{level}]: {status.message}'] + [
        f'  {kv.key}: {kv.value}' for kv in status.values]


def status(topic: str, follow: bool, timeout: float, ros_args=(), out=None) -> tuple[int, str]:
    """
    Print the nodes' newest status, or follow it; return (exit code, error line).

    The status is a DiagnosticArray on ``topic``.

    Without ``follow``: the newest status of every node publishing on the topic (each
    publishes once a second), once all have been heard, two seconds after the first at the
    least and five at most; with it: every message as it comes, until Ctrl-C.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    out = out or sys.stdout
    # best effort takes reliable and best-effort publishers alike
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                     reliability=ReliabilityPolicy.BEST_EFFORT)
    with client_node(ros_args) as (node, executor):
        newest: dict[str, object] = {}
        first: list[float] = []

        def on_status(msg):
            for st in msg.status:
                newest[st.name] = st
                if follow:
                    print('\n'.join(status_lines(st)), file=out, flush=True)
            if follow and msg.status:
                print(file=out, flush=True)
            if not first:
                first.append(time.monotonic())
        sub = node.create_subscription(DiagnosticArray, topic, on_status, qos)
        name = sub.topic_name
        if not _spin_until(executor, lambda: bool(first), time.monotonic() + timeout):
            return EXIT_NO_ANSWER, (f'no status on {name} within {timeout:g} s (is a node '
                                    f'running, with ROS_DOMAIN_ID={_domain()}?)')
        if follow:
            return _follow(executor)
        # every node publishes its status once a second: a period after the first, each
        # publisher has been heard (a busy node, one still being discovered: 5 s at most)
        # (two periods: a publisher still being discovered is not counted yet)
        _spin_until(executor, lambda: time.monotonic() > first[0] + 2 * STATUS_PERIOD_S
                    and len(newest) >= node.count_publishers(name),
                    first[0] + 5.0)
        print('\n\n'.join('\n'.join(status_lines(newest[k])) for k in sorted(newest)),
              file=out, flush=True)
        return 0, ''


def _follow(executor) -> tuple[int, str]:
    """
    Spin until Ctrl-C (SIGINT) or SIGTERM; return (0, '').

    The signal only sets a flag, seen within the spin's 0.2 s. With rclpy's own handler
    (a shutdown of the context, or a KeyboardInterrupt wherever the main thread was), a
    client on a loaded machine once still ran 15 s after Ctrl-C.
    """
    import signal
    from rclpy.executors import ExternalShutdownException
    stop: list[int] = []
    old = {sig: signal.signal(sig, lambda number, frame: stop.append(number))
           for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.2)
    except ExternalShutdownException:
        pass
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return 0, ''


def cmd_status(args) -> int:
    if not args.timeout > 0:
        raise UsageError('--timeout must be positive (seconds)')
    try:
        code, line = status(args.topic, args.follow, args.timeout, args.ros_args)
    except KeyboardInterrupt:
        if not args.follow:
            raise
        return 0                        # Ctrl-C ends --follow: what it is for
    if code:
        print(f'rvcal status: error: {line}', file=sys.stderr)
    return code


def add_client_args(parser, command: str, group_title: str | None = None) -> None:
    """Add ``--service`` and ``--timeout`` for ``rvcal <command>``'s live call."""
    name, timeout, _ = SERVICES[command]
    g = parser.add_argument_group(group_title) if group_title else parser
    g.add_argument('--service', default=None,
                   help=f'the std_srvs/Trigger service to call (default: {name} in the '
                        f'client\'s namespace: /rvcal/{name}, or /NS/{name} with '
                        f'--ros-args -r __ns:=/NS)')
    g.add_argument('--timeout', type=float, default=timeout, metavar='S',
                   help='give up after S seconds without a reply (exit 4; the service '
                        f'itself is looked for {DISCOVERY_S:g} s at most) (default: '
                        '%(default)g)')


def _handler(command: str):
    def handle(args) -> int:
        return run_client(command, args.service, args.timeout, args.ros_args)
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
        p.set_defaults(func=_handler(command), ros_client=True)

    p = subparsers.add_parser(
        'param', help='live: get or set a parameter of a running node',
        description='Get or set a parameter of a running node (the recorder\'s setup or '
                    'role, the calibrator\'s target_accuracy ...) through its '
                    'rcl_interfaces parameter services, as ros2 param get|set does. NODE: '
                    'recorder, calibrator, sim_arm, compensator (in the client\'s '
                    'namespace, /rvcal) or a full name (/cell2/recorder). The node '
                    'validates a set: exit 3 with its reason when it refuses (a value out '
                    'of range, a read-only parameter), 4 when no node answers.')
    p.add_argument('action', choices=('get', 'set'))
    p.add_argument('node', metavar='NODE')
    p.add_argument('name', metavar='NAME')
    p.add_argument('value', metavar='VALUE', nargs='?',
                   help='set: the new value (YAML: 0.5, true, [1.0, 2.0]; a string '
                        'parameter takes the text as it is)')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='give up after S seconds (exit 4) (default: %(default)g)')
    p.set_defaults(func=cmd_param, ros_client=True)

    p = subparsers.add_parser(
        'status', help='live: the running nodes\' status (next target, advice ...)',
        description='Print the running nodes\' status (diagnostic_msgs/DiagnosticArray '
                    'on /rvcal/status: poses, predicted accuracy, verdict and what would '
                    'help, next target ...): the newest of every node, or with --follow '
                    'each as it comes until Ctrl-C. Exit 4 when none comes within '
                    '--timeout.')
    p.add_argument('--follow', '-f', action='store_true',
                   help='keep printing each status as it comes (Ctrl-C ends)')
    p.add_argument('--topic', default='status',
                   help='the status topic (default: status in the client\'s namespace: '
                        '/rvcal/status)')
    p.add_argument('--timeout', type=float, default=10.0, metavar='S',
                   help='wait S seconds for a first status (exit 4) (default: %(default)g)')
    p.set_defaults(func=cmd_status, ros_client=True)
