"""What every rvcal node shares: QoS profiles, parameter declaration, diagnostics, main loop."""
from __future__ import annotations

import math
import os
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import rclpy
from rclpy.executors import (ExternalShutdownException, MultiThreadedExecutor,
                             SingleThreadedExecutor)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from ..errors import ParameterError, RvcalError


def _rcl_error() -> type:
    """
    Return the exception rcl's failures raise (``rclpy.init`` on bad --ros-args, ...).

    rclpy has no public name for it (Jazzy: only ``rclpy._rclpy_pybind11.RCLError``,
    which rclpy itself reaches through its implementation singleton): the one place it
    is looked up, so that a rename costs one line.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation
    return rclpy_implementation.RCLError


RCLError = _rcl_error()


def _qos(depth: int, reliability=ReliabilityPolicy.RELIABLE,
         durability=DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=reliability, durability=durability)


# Captures, events and results: reliable + transient_local, deep enough for a session,
# so a node started late still gets every pose and the last result.
LATCHED_DEPTH = 10000
QOS_LATCHED = _qos(LATCHED_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_RESULT = _qos(1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Joint states: the sensor stream. Reliable (as robot_state_publisher and most drivers
# publish), volatile, a deep queue so that a 1 kHz stream is not dropped by a busy node.
QOS_STREAM = _qos(1000)
# ... subscribed reliable, and best effort (as robot_state_publisher takes them,
# SensorDataQoS) once a publisher offers only best effort, which a reliable subscription
# never matches; a driver publishing sensor-data QoS is common (MatchedSubscription).
# Not best effort always: under load a best-effort reader drops a reliable driver's
# samples (11 of 192 in a test on a loaded machine); the same deep queue
QOS_STREAM_IN = _qos(1000, reliability=ReliabilityPolicy.BEST_EFFORT)
# Services that take bursts: the default request queue (depth 10) drops the requests of a
# burst beyond ten while the node works on one (captures waiting, a calibration running)
QOS_SERVICE = _qos(1000)
QOS_STATUS = _qos(10)
# /diagnostics as diagnostic_updater publishes it (reliable, volatile): what the
# diagnostic aggregator and rqt_robot_monitor subscribe to.
QOS_DIAGNOSTICS = QOS_STATUS
DIAGNOSTICS_TOPIC = '/diagnostics'

NAMESPACE = 'rvcal'


# ============================================================================ parameters
@dataclass
class Spec:
    """
    A parameter: its default (which gives its type), description and limits.

    ``check``/``why``: an extra test of the value and what it asks for (``why`` may be a
    function of the value that says what is wrong with it). ``low``/``high``:
    an inclusive range (published in the descriptor). ``read_only``: set at start only
    (``-p``, ``--params-file``), refused at run time. ``constraints``: the descriptor's
    ``additional_constraints`` when the range and ``why`` do not say it.
    """

    name: str
    default: Any
    description: str
    check: Callable[[Any], bool] | None = None
    why: str | Callable[[Any], str] = ''
    read_only: bool = False
    low: float | None = None
    high: float | None = None
    constraints: str = ''

    @property
    def is_float(self) -> bool:
        return isinstance(self.default, float)

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only,
                                dynamic_typing=self.is_float)
        if self.low is not None or self.high is not None:
            lo = -math.inf if self.low is None else self.low
            hi = math.inf if self.high is None else self.high
            if self.is_float:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
            else:
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        limits = self.constraints or self.limits_text()
        if limits:
            d.additional_constraints = limits
        return d

    def limits_text(self) -> str:
        if self.low is not None and self.high is not None:
            return f'from {self.low:g} to {self.high:g}'
        if self.low is not None:
            return f'at least {self.low:g}'
        if self.high is not None:
            return f'at most {self.high:g}'
        return self.why if isinstance(self.why, str) else ''

    def validate(self, value: Any) -> tuple[Any, str]:
        """(value converted to the parameter's type, '') or (None, why it is refused)."""
        bad = f'parameter {self.name}={value!r} is invalid: '
        if self.is_float:
            # a float parameter also accepts an integer (``-p still_window_s:=1``)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return None, bad + 'a number expected'
            value = float(value)
            if not math.isfinite(value):
                return None, bad + 'a finite number expected'
        elif isinstance(self.default, bool):
            if not isinstance(value, bool):
                return None, bad + 'true or false expected'
        elif isinstance(self.default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                return None, bad + 'an integer expected'
        elif isinstance(self.default, str) and not isinstance(value, str):
            return None, bad + 'a string expected'
        if (self.low is not None and value < self.low) or \
                (self.high is not None and value > self.high):
            return None, bad + f'must be {self.limits_text()}'
        if self.check is not None and not self.check(value):
            why = self.why(value) if callable(self.why) else self.why
            return None, bad + (why or self.description)
        return value, ''


def model_file_problem(value: Any) -> str:
    """
    Return '' for the path of an existing model file, else what is wrong with it.

    A relative path is read from the node's working directory (where it was started: for
    ``ros2 launch``, where that was run), which the answer names.
    """
    if not isinstance(value, str) or not value:
        return 'the path of the model YAML is required (-p model_file:=MODEL.yaml)'
    path = Path(value)
    if path.is_file():
        return ''
    if path.is_absolute():
        return f'model file not found: {value}'
    return (f'model file not found: {value} (a relative model_file is read from the '
            f'working directory, {os.getcwd()}, where the node was started: give an '
            'absolute path)')


def message_class(type_name: str) -> type:
    """Return the rclpy message class of a type name ('geometry_msgs/msg/PoseStamped')."""
    import importlib
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def declare_spec(node: Node, spec: Spec) -> Any:
    """
    Declare ``spec`` on ``node`` with its descriptor; return its validated value.

    A bad value raises ParameterError, which ``run`` turns into one line and exit 2.
    """
    try:
        node.declare_parameter(spec.name, spec.default, spec.descriptor())
    except InvalidParameterTypeException as exc:
        raise ParameterError(f'parameter {spec.name}: wrong type ({exc})') from None
    except InvalidParameterValueException as exc:   # out of the descriptor's range
        raise ParameterError(f'parameter {spec.name} is invalid: must be '
                             f'{spec.limits_text()} ({exc})') from None
    value, why = spec.validate(node.get_parameter(spec.name).value)
    if why:
        raise ParameterError(why)
    return value


def validate_parameters(specs: dict[str, Spec], params) -> tuple[dict[str, Any], str]:
    """
    Validate a run-time set of parameters (an on-set-parameters callback's list).

    Return ({name: value converted to its type}, '') when every one with a spec in
    ``specs`` is valid (the others are left out), else ({}, why the first bad one is
    refused): nothing is applied until all of a set are.
    """
    values = {}
    for p in params:
        spec = specs.get(p.name)
        if spec is None:
            continue
        value, why = spec.validate(p.value)
        if why:
            return {}, why
        values[p.name] = value
    return values, ''


def declare(node: Node, name: str, default: Any, description: str,
            check: Callable[[Any], bool] | None = None, why: str | Callable[[Any], str] = '', *,
            read_only: bool = False, low: float | None = None,
            high: float | None = None) -> Any:
    """
    Declare a parameter with a description; validate its value (exit 2 when bad).

    A float parameter also accepts an integer (``-p still_window_s:=1``). ``read_only``
    and the range ``low``..``high`` go into the descriptor (see :class:`Spec`).
    """
    return declare_spec(node, Spec(name, default, description, check, why, read_only,
                                   low, high))


# ============================================================================ diagnostics
def diagnostic_status(name: str, level: bytes, message: str, values: dict,
                      hardware_id: str = ''):
    """Make a diagnostic_msgs/DiagnosticStatus; ``values`` are turned into strings."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=str(v))
                                    for k, v in values.items()])


class Diagnostics:
    """
    Publish a node's DiagnosticStatus entries on ``/diagnostics``.

    ``/diagnostics`` is absolute, as diagnostic_updater does; the entries are stamped by
    the node clock, and optionally published on the node's own status topic too::

        self.diagnostics = Diagnostics(self, also='status')
        self.diagnostics.publish([diagnostic_status(...)])
    """

    def __init__(self, node: Node, also: str | None = None, topic: str = DIAGNOSTICS_TOPIC):
        from diagnostic_msgs.msg import DiagnosticArray
        self._type = DiagnosticArray
        self.node = node
        self.publishers = [node.create_publisher(DiagnosticArray, topic, QOS_DIAGNOSTICS)]
        if also:
            self.publishers.append(node.create_publisher(DiagnosticArray, also, QOS_STATUS))

    def publish(self, statuses: Iterable) -> Any:
        msg = self._type(status=list(statuses))
        msg.header.stamp = self.node.get_clock().now().to_msg()
        for pub in self.publishers:
            pub.publish(msg)
        return msg


# ============================================================================ matching
def publishers_note(node: Node, topic: str, type_name: str, qos: QoSProfile,
                    none_ok: bool = False) -> str:
    """
    Say why nothing arrives on ``topic``: no publisher, another type, an incompatible QoS.

    Return '' when a publisher of ``type_name`` (``pkg/msg/Name``) with a QoS that
    matches ``qos`` (the subscription's) is there: then it has just not sent yet, and
    with ``none_ok`` when there is no publisher at all. A publisher DDS does not match is
    otherwise only named in the log (rmw's "incompatible QoS" warning).
    """
    from rclpy.qos import QoSCompatibility, qos_check_compatible
    try:
        infos = node.get_publishers_info_by_topic(topic)
    except Exception:                     # noqa: BLE001 - the graph is not there (shutdown)
        return ''
    if not infos:
        return '' if none_ok else f'no publisher on {topic}'
    # a node's name comes a little after its publisher on the graph: 'a publisher' until
    who = (lambda i: f'{i.node_namespace.rstrip("/")}/{i.node_name}' if i.node_name and
           i.node_name != '_NODE_NAME_UNKNOWN_' else 'a publisher')
    wrong = [i for i in infos if i.topic_type != type_name]
    right = [i for i in infos if i.topic_type == type_name]
    bad = []
    for i in right:
        compat, why = qos_check_compatible(i.qos_profile, qos)
        if compat == QoSCompatibility.ERROR:
            bad.append((i, why))
    if len(bad) < len(right):
        return ''
    parts = [f'{who(i)} publishes {i.topic_type}, not {type_name}' for i in wrong[:2]]
    parts += [f'{who(i)} publishes with a QoS this subscription cannot match '
              f'({_qos_text(i.qos_profile)} offered, {_qos_text(qos)} asked: '
              f'{_reason(why)})' for i, why in bad[:2]]
    return f'{len(infos)} publisher{"s" if len(infos) > 1 else ""} on {topic}, none ' \
        f'usable: ' + '; '.join(parts)


class MatchedSubscription:
    """
    A subscription whose reliability follows its publishers' (rosbag2's adaptive QoS).

    Reliable while every publisher on the topic offers reliable (no sample of a reliable
    driver is dropped by a busy subscriber), best effort as soon as one offers only best
    effort (a driver with sensor-data QoS), which a reliable subscription would never
    match. :meth:`follow` (called from a timer) re-subscribes when the publishers change;
    ``say`` is told every switch in one line.
    """

    def __init__(self, node: Node, msg_type, topic: str, callback, reliable: QoSProfile,
                 best_effort: QoSProfile, say: Callable[[str], None], **kwargs):
        self.node, self.msg_type, self.callback, self.kwargs = node, msg_type, callback, kwargs
        self.profiles = {True: reliable, False: best_effort}
        self.say = say
        self.reliable = self._wanted(topic, default=True)
        self.sub = node.create_subscription(msg_type, topic, callback,
                                            self.profiles[self.reliable], **kwargs)
        self.topic_name = self.sub.topic_name

    @property
    def qos(self) -> QoSProfile:
        return self.profiles[self.reliable]

    def _wanted(self, topic: str, default: bool) -> bool:
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:                 # noqa: BLE001 - the graph is not there (shutdown)
            return default
        if not infos:
            return default
        return all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)

    def follow(self) -> None:
        """Re-subscribe with the reliability the topic's publishers now need, if changed."""
        want = self._wanted(self.topic_name, self.reliable)
        if want == self.reliable:
            return
        self.node.destroy_subscription(self.sub)
        self.reliable = want
        self.sub = self.node.create_subscription(self.msg_type, self.topic_name,
                                                 self.callback, self.qos, **self.kwargs)
        self.say(f'{self.topic_name}: subscribed '
                 + ('reliable (every publisher offers reliable)' if want else
                    'best effort (a publisher offers only best effort)'))


def service_servers(node: Node, service: str) -> tuple[int, list[str]]:
    """
    Return how many answer ``service`` and, when more than one, the nodes offering it.

    The nodes by fully qualified name (one that leaves meanwhile is skipped).
    """
    count = node.count_services(service)
    servers = []
    for name, ns in (node.get_node_names_and_namespaces() if count > 1 else ()):
        try:
            offered = node.get_service_names_and_types_by_node(name, ns)
        except Exception:  # noqa: BLE001 - the node left meanwhile
            continue
        if any(s == service for s, _ in offered):
            servers.append(f'{ns.rstrip("/")}/{name}')
    return count, servers


def topic_publishers(node: Node, topic: str) -> list[str]:
    """Return the fully qualified names of the nodes publishing ``topic`` (one per publisher)."""
    return [f'{e.node_namespace.rstrip("/")}/{e.node_name}'
            for e in node.get_publishers_info_by_topic(topic)]


def _reason(why) -> str:
    """Return rclpy's compatibility reason without its level and trailing ';'."""
    text = ' '.join(str(why).split())
    for level in ('ERROR:', 'WARNING:'):
        text = text.removeprefix(level).strip()
    return text.rstrip(';').strip()


def _qos_text(qos: QoSProfile) -> str:
    rel = {ReliabilityPolicy.RELIABLE: 'reliable',
           ReliabilityPolicy.BEST_EFFORT: 'best effort'}.get(qos.reliability, 'any')
    dur = {DurabilityPolicy.TRANSIENT_LOCAL: 'transient_local',
           DurabilityPolicy.VOLATILE: 'volatile'}.get(qos.durability, 'any')
    return f'{rel}, {dur}'


# ============================================================================ helper nodes
def helper_node(owner: Node, suffix: str) -> Node:
    """
    Make a helper node of ``owner`` in its process: ``<owner's name>_<suffix>``, same namespace.

    launch_ros starts a node as ``EXE --ros-args -r __node:=NAME -r __ns:=/NS --params-file
    ...``: global arguments, and ``__node:=`` renames every node of the process, so a helper
    made with them would take the owner's name. The helper ignores the global arguments
    (``use_global_arguments=False``) and is given the owner's resolved name and namespace
    instead; it declares no parameters (none to read from a params file, no parameter
    services). Topic names it uses must be resolved by the owner first
    (``owner.resolve_topic_name(name)``): then the owner's remaps, node-specific ones
    included, apply to the helper's subscriptions too.
    """
    return Node(f'{owner.get_name()}_{suffix}', namespace=owner.get_namespace(),
                context=owner.context, use_global_arguments=False,
                start_parameter_services=False)


# ============================================================================ remaps
def ros_args_remaps(args: list[str]) -> list[tuple[int, str]]:
    """Return (index in ``args``, rule) of every ``-r``/``--remap`` rule of ``--ros-args``."""
    found, inside = [], False
    for i, a in enumerate(args):
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a in ('-r', '--remap') and i + 1 < len(args):
            found.append((i + 1, args[i + 1]))
    return found


def _split_rule(rule: str) -> tuple[str, str, str]:
    """Return (node prefix or '', from, to) of a remap rule ``[node:]from:=to``."""
    lhs, _, to = rule.partition(':=')
    prefix, colon, name = lhs.rpartition(':')
    return (prefix, name, to) if colon else ('', lhs, to)


def undo_shell_tilde(args: list[str], private_names: Iterable[str]) -> tuple[list[str], list]:
    """
    Give back the ``~`` a shell expanded in a remap of one of the node's private names.

    An unquoted ``-r ~/trajectory_out:=/ctrl/joint_trajectory`` reaches the node as ``-r
    /home/me/trajectory_out:=...`` (bash expands a word's leading ``~``), a rule that
    matches nothing, so the remap would silently do nothing. A rule whose left side is
    ``$HOME/<one of private_names>`` is taken as the ``~/<name>`` it was written as.
    Return (the arguments, [(as received, as taken)]).
    """
    home = os.path.expanduser('~').rstrip('/')
    private = set(private_names)
    if not home or not private:
        return list(args), []
    out, fixed = list(args), []
    for i, rule in ros_args_remaps(out):
        prefix, name, to = _split_rule(rule)
        if name.startswith(home + '/') and name[len(home) + 1:] in private:
            out[i] = (f'{prefix}:' if prefix else '') + f'~/{name[len(home) + 1:]}:={to}'
            fixed.append((rule, out[i]))
    return out, fixed


def node_names(node: Node) -> set[str]:
    """Return the resolved names of the node's (and its helper nodes') topics and services."""
    names = set()
    for n in [node, *getattr(node, 'side_nodes', ())]:
        names.update(e.topic_name for e in (*n.publishers, *n.subscriptions))
        names.update(e.srv_name for e in n.services)
    return names


def unmatched_remaps(node: Node, args: list[str]) -> list[str]:
    """
    Return a warning for each remap rule of ``args`` that renamed none of the node's names.

    A rule applies when its node prefix (if any) is this node's name; it took effect when
    the name it maps to is one of the node's resolved names. One that did not names what
    its left side expands to and the node's names of the same last part (``joint_states``
    in the namespace ``/rvcal`` is ``/rvcal/joint_states``, not ``/joint_states``).
    """
    names = node_names(node)
    warnings = []
    for _, rule in ros_args_remaps(args):
        prefix, name, to = _split_rule(rule)
        if prefix and prefix != node.get_name() or name.startswith('__'):
            continue
        try:
            src = node.resolve_topic_name(name, only_expand=True)
            dst = node.resolve_topic_name(to, only_expand=True)
        except Exception:                 # noqa: BLE001 - rcl refused it at init already
            continue
        if dst in names:
            continue
        base = src.rsplit('/', 1)[-1]
        near = sorted(n for n in names if n.rsplit('/', 1)[-1] == base)
        warnings.append(
            f'the remap {rule!r} renames nothing: {name} is {src} for this node, which has '
            f'no such topic or service' + (f' (it has {", ".join(near)}: write -r '
                                           f'{near[0]}:={to})' if near else ''))
    return warnings


# ============================================================================ main loop
class Spinner:
    """
    An executor spinning one helper node in a thread of its own.

    ``stop()`` shuts it down and joins the thread.

    ``kind='events'``: rclpy's EventsExecutor (C++, rclpy.experimental in Jazzy), about a
    quarter of the CPU of the SingleThreadedExecutor per message (bench/bench_recorder.py).
    Its ``spin()`` busy-loops without delivering anything in rclpy 7.1.6 (measured), so it
    is driven by ``spin_until_future_complete`` on a future that completes at ``stop()``.
    ``kind='single'``: a SingleThreadedExecutor (also the fall-back when the
    EventsExecutor is not there).
    """

    def __init__(self, node: Node, kind: str = 'single'):
        from rclpy.task import Future
        self.node = node
        self.kind = kind
        self.executor = None
        if kind == 'events':
            try:
                from rclpy.experimental import EventsExecutor
                self.executor = EventsExecutor(context=node.context)
            except ImportError:
                self.kind = 'single'
        if self.executor is None:
            self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._stop = Future()
        self.thread = threading.Thread(target=self._spin, daemon=True,
                                       name=f'spin {node.get_name()}')

    def start(self) -> 'Spinner':
        self.thread.start()
        return self

    def _spin(self) -> None:
        try:
            if self.kind == 'events':
                while self.node.context.ok() and not self._stop.done():
                    self.executor.spin_until_future_complete(self._stop, timeout_sec=0.5)
            else:
                self.executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException, RCLError):
            pass

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop spinning and join the thread; False if it did not end in time."""
        if not self._stop.done():
            self._stop.set_result(True)
        try:
            self.executor.wake()
            self.executor.shutdown(timeout_sec=timeout)
        except (RCLError, RuntimeError):
            pass
        if self.thread.is_alive() and self.thread is not threading.current_thread():
            self.thread.join(timeout)
        return not self.thread.is_alive()


def _rcl_message(exc: Exception) -> str:
    """Return the first clause of an rcl error (without its C source locations)."""
    return str(exc).split(', at ')[0].strip()


WAKE_PERIOD_S = 0.5


def keep_awake(node: Node) -> None:
    """
    Add a wall-clock (steady) timer that wakes the node's executor twice a second.

    rclpy's executor can miss the wake-up of a signal (it wakes before the context is
    shut down and waits again): a timer bounds that wait. The nodes' own timers run on
    the node clock, which with ``use_sim_time`` stands still when /clock stops: then only
    a steady timer still fires, and SIGTERM is still obeyed.
    """
    from rclpy.clock import Clock, ClockType
    node.create_timer(WAKE_PERIOD_S, lambda: None, clock=Clock(clock_type=ClockType.STEADY_TIME))


def run(node_factory: Callable[[], Node], args: list[str] | None = None,
        threads: int = 2, name: str | None = None) -> int:
    """
    Run the rclpy main loop: clean shutdown on SIGINT/SIGTERM (node.close() in finally).

    The node is spun by a MultiThreadedExecutor of ``threads`` threads, or by a
    SingleThreadedExecutor when ``threads`` is 1. Nodes in its optional ``side_nodes``
    attribute each get an executor in a thread of their own (:class:`Spinner`, of the
    kind the node's optional ``side_executor`` attribute names): the way to take a kHz
    stream. At exit every executor is shut down and its thread joined before the node
    is closed and destroyed. Unparsable ``--ros-args`` (rcl refuses them) and bad
    parameters give one line on stderr (``name: error: ...``; default ``rvcal_<class>``)
    and exit 2.
    """
    prog = name or f'rvcal_{getattr(node_factory, "__name__", "node").lower()}'
    args, tilde = undo_shell_tilde(list(args if args is not None else sys.argv),
                                   getattr(node_factory, 'PRIVATE_NAMES', ()))
    try:
        rclpy.init(args=args)
    except RCLError as exc:
        print(f'{prog}: error: {_rcl_message(exc)}', file=sys.stderr)
        return 2
    node = None
    executor = None
    spinners: list[Spinner] = []
    code = 0
    try:
        node = node_factory()
        for got, taken in tilde:
            node.get_logger().warning(f'the remap {got!r} is taken as {taken!r} (the shell '
                                      f'expanded its ~: quote the rule)')
        for warning in unmatched_remaps(node, args):
            node.get_logger().warning(warning)
        kind = getattr(node, 'side_executor', 'single')
        for side in getattr(node, 'side_nodes', ()):
            spinners.append(Spinner(side, kind).start())
        executor = (SingleThreadedExecutor() if threads <= 1
                    else MultiThreadedExecutor(num_threads=threads))
        keep_awake(node)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError as exc:
        # a signal shut the context down while the executor built its wait set
        if rclpy.ok():
            print(f'{prog}: error: {_rcl_message(exc)}', file=sys.stderr)
            code = 2 if node is None else 1
    except RvcalError as e:
        print(f'{getattr(node, "get_name", lambda: prog)()}: error: {e}', file=sys.stderr)
        code = 2
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        for spinner in spinners:
            spinner.stop()
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            for side in getattr(node, 'side_nodes', ()):
                side.destroy_node()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
