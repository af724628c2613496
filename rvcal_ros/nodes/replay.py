"""
``rvcal replay SESSION``: republish a recorded session onto the ROS graph.

More in docs/modules.md, ``rvcal_ros/nodes/replay.py``.
"""
from __future__ import annotations

import importlib
import signal
import sys
import threading
import time

from ..errors import RvcalError, UsageError
from ..bag import iter_messages, open_session, session_qos, session_topics
from ..bag.qos import replay_profile

# latched when the bag does not say how a topic was recorded
LATCHED_TOPICS = ('/rvcal/poses', '/rvcal/events', '/rvcal/calibration', '/rvcal/markers',
                  '/rvcal/robot_description')
ACK_TIMEOUT_S = 5.0


def message_class(type_name: str):
    """Return the rclpy message class of 'pkg/msg/Type'."""
    try:
        pkg, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise UsageError(f'cannot republish type {type_name!r}: no such message '
                         'package installed') from None


def _open(path):
    try:
        return open_session(path)
    except (OSError, RvcalError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None


def _plan(path, topics):
    try:
        recorded = session_topics(path)          # name -> (type, count)
    except (OSError, RvcalError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None
    chosen = list(recorded) if not topics else list(topics)
    missing = [t for t in chosen if t not in recorded]
    if missing:
        raise UsageError(f'{path}: no topic {", ".join(missing)} '
                         f'(recorded: {", ".join(recorded) or "none"})')
    return {t: recorded[t] for t in chosen}          # topic -> (type, count)


def topic_profiles(path, topics) -> dict[str, dict]:
    """
    Return the QoS (:func:`~rvcal_ros.bag.qos.replay_profile`) each topic is republished with.

    From the bag's recorded offers; a topic recorded without any: latched
    (:data:`LATCHED_TOPICS`, depth as the recorder's) or reliable + volatile.
    """
    from .common import LATCHED_DEPTH, QOS_STREAM
    recorded = session_qos(path)
    out = {}
    for t in topics:
        prof = replay_profile(recorded.get(t, []), min_volatile_depth=QOS_STREAM.depth)
        if prof is None:
            latched = t in LATCHED_TOPICS
            prof = {'history': 'keep_last',
                    'depth': LATCHED_DEPTH if latched else QOS_STREAM.depth,
                    'reliability': 'reliable',
                    'durability': 'transient_local' if latched else 'volatile'}
        out[t] = prof
    return out


def _qos(profile: dict):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    keep_all = profile['history'] == 'keep_all'
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=max(int(profile['depth']), 1),
        reliability=ReliabilityPolicy.BEST_EFFORT if profile['reliability'] == 'best_effort'
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if profile['durability'] ==
        'transient_local' else DurabilityPolicy.VOLATILE)


def replay(path, rate: float = 1.0, topics=None, loop: bool = False, *,
           start_delay_s: float = 2.0, progress=None, context=None) -> dict:
    """Republish ``path``; returns counts and rates. Stops on Ctrl-C / SIGTERM."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node

    from .common import NAMESPACE, RCLError

    if not rate > 0:
        raise UsageError(f'--rate must be > 0, not {rate:g}')
    path = _open(path)                        # read once, also across --loop passes
    chosen = _plan(path, topics)
    out = progress if progress is not None else sys.stderr
    print(f'replaying {path} ({sum(c for _, c in chosen.values())} messages) at {rate:g}x'
          + (' in a loop (Ctrl-C stops)' if loop else ''), file=out, flush=True)
    profiles = topic_profiles(path, chosen)
    own = context is None
    previous_term = None
    if own:
        from rclpy.context import Context
        context = Context()
        rclpy.init(context=context)
    node = Node('replay', namespace=NAMESPACE, context=context)
    # a context shut down elsewhere (a caller's signal handler) ends any wait at once
    stopped = threading.Event()
    context.on_shutdown(stopped.set)
    pubs = {t: node.create_publisher(message_class(ty), t, _qos(profiles[t]))
            for t, (ty, _) in chosen.items()}
    if own and threading.current_thread() is threading.main_thread():
        # rclpy installs no signal handlers for a context of our own: SIGTERM would kill
        # the process before the finally below lets subscribers acknowledge the tail;
        # make it a KeyboardInterrupt, as SIGINT is
        previous_term = signal.signal(signal.SIGTERM, signal.default_int_handler)
    sent = passes = 0
    first_log = last_log = None
    t_start = time.monotonic()
    try:
        # discovery: give subscribers up to start_delay_s to match every publisher
        deadline = time.monotonic() + start_delay_s
        while time.monotonic() < deadline and context.ok() and \
                not all(p.get_subscription_count() for p in pubs.values()):
            stopped.wait(0.05)
        t_start = time.monotonic()
        while context.ok():
            t0_wall, t0_log = time.monotonic(), None
            next_report = t0_wall + 5.0
            for topic, _, log_ns, _, data in iter_messages(path, list(chosen)):
                if t0_log is None:
                    t0_log = log_ns
                    first_log = log_ns if first_log is None else first_log
                delay = t0_wall + (log_ns - t0_log) / 1e9 / rate - time.monotonic()
                if delay > 0 and stopped.wait(delay):
                    break
                try:
                    pubs[topic].publish(data)
                except RCLError:
                    if context.ok():
                        raise
                    break                    # a signal shut the context down
                sent += 1
                last_log = log_ns
                if time.monotonic() >= next_report:
                    next_report += 5.0
                    print(f'replay: {sent} messages, {(log_ns - t0_log) / 1e9:.1f} s of '
                          'the session', file=out, flush=True)
            passes += 1
            if not loop:
                break
    except KeyboardInterrupt:
        pass
    finally:
        elapsed = time.monotonic() - t_start
        # reliable delivery: let subscribers acknowledge the tail before the node goes
        for pub in pubs.values():
            if context.ok():
                pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        node.destroy_node()
        if own:
            context.try_shutdown()
            if previous_term is not None:
                signal.signal(signal.SIGTERM, previous_term)
    span = ((last_log or 0) - (first_log or 0)) / 1e9
    recorded_rate = (sent / passes if passes else sent) / span if span > 0 else 0.0
    return {'messages': sent, 'passes': passes, 'elapsed_s': elapsed,
            'rate_msgs_s': sent / elapsed if elapsed > 0 else 0.0,
            'recorded_rate_msgs_s': recorded_rate}


def _run(args) -> int:
    stats = replay(args.session, args.rate, args.topics, args.loop,
                   start_delay_s=args.start_delay)
    print(f'republished {stats["messages"]} messages in {stats["elapsed_s"]:.1f} s: '
          f'{stats["rate_msgs_s"]:.0f} msg/s (recorded {stats["recorded_rate_msgs_s"]:.0f} '
          f'msg/s x {args.rate:g})')
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'replay', help='republish a recorded session onto the ROS graph',
        description='Republish a session (bag folder or .mcap) with its recorded timing.')
    p.add_argument('session', help='bag folder or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    p.add_argument('--loop', action='store_true', help='start over at the end')
    p.add_argument('--start-delay', type=float, default=2.0, metavar='S',
                   help='wait up to S seconds for a subscriber on every topic (default 2)')
    p.set_defaults(func=_run)
