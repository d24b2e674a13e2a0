# SPDX-License-Identifier: Apache-2.0
"""
redrive: feed a bag's recorded inputs into live nodes and compare their outputs with the bag's.

``redrive BAG [--topics-in T ...] [--compare T ...] [--timeout S] [--tolerance REL]
[--abs-tolerance ABS]`` publishes the recorded input messages (default ``/pegflex/scan``) one
at a time to the nodes already running on the graph, waits for their outputs on the compared
topics (default ``/pegflex/deformation /pegflex/features``), pairs each output with the recorded
one of the same ``object_id`` (the n-th live with the n-th recorded), compares them field by
field and prints a summary per topic. Exit code 0 when every recorded output came back equal,
1 on any differing field or missing output, 2 when the bag or the arguments are unusable.

The comparison (:func:`compare_messages`, :func:`compare_topic`, :func:`format_report`) works
on decoded message objects through their ``get_fields_and_field_types`` and never imports
rclpy; only :func:`main` talks to the graph.
"""

import argparse
import array
from dataclasses import dataclass, field
import math
import re
import sys
import threading
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

DEFAULT_INPUTS = ['/pegflex/scan']
DEFAULT_COMPARED = ['/pegflex/deformation', '/pegflex/features']
IGNORED_FIELDS = ('header.stamp',)
_INDEX = re.compile(r'\[\d+\]')


@dataclass(frozen=True)
class Tolerance:
    """Numbers a, b are equal when ``|a - b| <= max(absolute, relative * max(|a|, |b|))``."""

    relative: float = 1e-6
    absolute: float = 1e-9

    def __post_init__(self) -> None:
        if not (self.relative >= 0 and self.absolute >= 0):
            raise ValueError(f'tolerances must be >= 0, got relative {self.relative}, '
                             f'absolute {self.absolute}')

    def equal(self, a: float, b: float) -> bool:
        """Return whether two numbers are equal within the tolerance (NaN equals NaN)."""
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        if a == b:
            return True
        return abs(a - b) <= max(self.absolute, self.relative * max(abs(a), abs(b)))


@dataclass(frozen=True)
class FieldDiff:
    """
    One field that differs between a recorded and a live message.

    ``path`` is the dotted field path (``deformed.control_points[3].z``, ``values``);
    ``difference`` the largest absolute difference of the numbers in it (``inf`` when the
    lengths, the types or non-numeric values differ); ``count`` how many elements of a number
    array differ and ``index`` where the largest difference is (None for scalars).
    """

    path: str
    expected: Any
    actual: Any
    difference: float
    count: int = 1
    index: Optional[int] = None
    kind: str = 'value'  # value | length | type

    def describe(self) -> str:
        """Return a one-line human reading of the difference."""
        if self.kind != 'value':
            return f'{self.path or "message"}: {self.kind} recorded {self.expected}, ' \
                f'live {self.actual}'
        where = f'[{self.index}]' if self.index is not None else ''
        text = f'{self.path}{where}: recorded {self.expected!r}, live {self.actual!r}'
        if math.isfinite(self.difference):
            text += f' (|diff| {self.difference:.3g}'
            text += f', {self.count} elements differ)' if self.index is not None else ')'
        return text


def _is_message(value: Any) -> bool:
    return hasattr(type(value), 'get_fields_and_field_types')


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) or \
        type(value).__module__ == 'numpy' and hasattr(value, 'dtype') and value.dtype.kind in 'iuf'


def _is_sequence(value: Any) -> bool:
    return isinstance(value, (list, tuple, array.array, bytes, bytearray)) or \
        type(value).__module__ == 'numpy' and hasattr(value, 'tolist')


def _compare(expected: Any, actual: Any, path: str, tolerance: Tolerance,
             ignore: Sequence[str], out: List[FieldDiff]) -> None:
    if path in ignore or any(path.endswith('.' + i) for i in ignore):
        return
    if _is_message(expected) and type(expected) is type(actual):
        for name in expected.get_fields_and_field_types():
            _compare(getattr(expected, name), getattr(actual, name),
                     f'{path}.{name}' if path else name, tolerance, ignore, out)
    elif _is_sequence(expected) and _is_sequence(actual):
        _compare_sequence(expected, actual, path, tolerance, ignore, out)
    elif _is_number(expected) and _is_number(actual):
        if not tolerance.equal(float(expected), float(actual)):
            out.append(FieldDiff(path, expected, actual, abs(float(expected) - float(actual))))
    elif type(expected) is not type(actual) and not (_is_message(expected) or
                                                     _is_message(actual)):
        out.append(FieldDiff(path, type(expected).__name__, type(actual).__name__, math.inf,
                             kind='type'))
    elif type(expected) is not type(actual) or expected != actual:
        out.append(FieldDiff(path, expected, actual, math.inf))


def _compare_sequence(expected: Any, actual: Any, path: str, tolerance: Tolerance,
                      ignore: Sequence[str], out: List[FieldDiff]) -> None:
    if isinstance(expected, (bytes, bytearray)) and expected == actual:
        return
    expected, actual = list(expected), list(actual)
    if len(expected) != len(actual):
        out.append(FieldDiff(path, len(expected), len(actual), math.inf, kind='length'))
        return
    if all(_is_number(e) and _is_number(a) for e, a in zip(expected, actual)):
        worst, count, at = 0.0, 0, None
        for i, (e, a) in enumerate(zip(expected, actual)):
            if not tolerance.equal(float(e), float(a)):
                count += 1
                d = abs(float(e) - float(a))
                d = math.inf if math.isnan(d) else d
                if at is None or d > worst:
                    worst, at = d, i
        if count:
            out.append(FieldDiff(path, expected[at], actual[at], worst, count, at))
        return
    for i, (e, a) in enumerate(zip(expected, actual)):
        _compare(e, a, f'{path}[{i}]', tolerance, ignore, out)


def compare_messages(expected: Any, actual: Any, tolerance: Tolerance = Tolerance(),
                     ignore: Sequence[str] = IGNORED_FIELDS) -> List[FieldDiff]:
    """
    Compare two ROS messages recursively, field by field; return the fields that differ.

    Numbers (also inside arrays) are equal within ``tolerance``; strings, booleans and the
    lengths of arrays must be equal. A path in ``ignore`` is skipped wherever it ends a field
    path (``header.stamp`` skips every header's stamp). Empty list: the messages are equal.
    """
    out: List[FieldDiff] = []
    if _is_message(expected) and type(expected) is not type(actual):
        return [FieldDiff('', type(expected).__name__, type(actual).__name__, math.inf,
                          kind='type')]
    _compare(expected, actual, '', tolerance, ignore, out)
    return out


def object_id(message: Any) -> str:
    """Return the message's ``object_id`` ('' for types without one; they pair by order)."""
    return str(getattr(message, 'object_id', ''))


@dataclass
class FieldSummary:
    """One field (array indices folded to ``[*]``) over every differing message of a topic."""

    messages: int
    largest: FieldDiff
    largest_object: str


@dataclass
class TopicReport:
    """The comparison of one topic: what was recorded, matched, equal, differing, missing."""

    topic: str
    recorded: int = 0
    matched: int = 0
    equal: int = 0
    differing: Dict[str, List[FieldDiff]] = field(default_factory=dict)  # object -> diffs
    missing: List[str] = field(default_factory=list)
    extra: List[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Return whether every recorded message came back equal."""
        return not self.differing and not self.missing

    def fields(self) -> Dict[str, FieldSummary]:
        """Summarise the differing fields: per folded path, messages and the largest diff."""
        summary: Dict[str, FieldSummary] = {}
        for obj, diffs in self.differing.items():
            seen = set()
            for diff in diffs:
                key = _INDEX.sub('[*]', diff.path) or '(message type)'
                entry = summary.get(key)
                if entry is None:
                    summary[key] = FieldSummary(1, diff, obj)
                    seen.add(key)
                    continue
                if key not in seen:
                    entry.messages += 1
                    seen.add(key)
                if diff.difference > entry.largest.difference:
                    entry.largest, entry.largest_object = diff, obj
        return summary


def compare_topic(topic: str, recorded: Sequence[Any], live: Sequence[Any],
                  tolerance: Tolerance = Tolerance(),
                  ignore: Sequence[str] = IGNORED_FIELDS) -> TopicReport:
    """
    Pair live with recorded messages by object_id (n-th with n-th) and compare each pair.

    A recorded message without a live partner is missing; a live one without a recorded
    partner is extra (reported, not a failure).
    """
    report = TopicReport(topic, recorded=len(recorded))
    by_id: Dict[str, List[Any]] = {}
    for message in live:
        by_id.setdefault(object_id(message), []).append(message)
    used: Dict[str, int] = {}
    for message in recorded:
        key = object_id(message)
        n = used.get(key, 0)
        used[key] = n + 1
        name = key if key else f'#{sum(used.values())}'
        if n >= len(by_id.get(key, [])):
            report.missing.append(name)
            continue
        report.matched += 1
        diffs = compare_messages(message, by_id[key][n], tolerance, ignore)
        if diffs:
            report.differing[name if n == 0 else f'{name} (#{n + 1})'] = diffs
        else:
            report.equal += 1
    for key, messages in by_id.items():
        report.extra.extend([key or '?'] * max(0, len(messages) - used.get(key, 0)))
    return report


def format_report(reports: Sequence[TopicReport], max_fields: int = 12) -> str:
    """Return the diff summary: a block per topic and a final OK / MISMATCH line."""
    lines = []
    for r in reports:
        lines.append(f'{r.topic}: {r.recorded} recorded, {r.matched} matched, {r.equal} equal, '
                     f'{len(r.differing)} differing, {len(r.missing)} missing, '
                     f'{len(r.extra)} extra')
        summary = sorted(r.fields().items(), key=lambda kv: (-kv[1].messages, kv[0]))
        if summary:
            lines.append('  differing fields (messages, largest difference):')
        for key, entry in summary[:max_fields]:
            lines.append(f'    {key}: {entry.messages} message(s); '
                         f'{entry.largest_object}: {entry.largest.describe()}')
        if len(summary) > max_fields:
            lines.append(f'    ... and {len(summary) - max_fields} more fields')
        if r.missing:
            lines.append(f'  missing (no live output): {", ".join(r.missing)}')
        if r.extra:
            lines.append(f'  extra (live, not recorded): {", ".join(r.extra)}')
    failed = [r.topic for r in reports if not r.ok]
    lines.append(f'redrive: MISMATCH on {", ".join(failed)}' if failed else
                 f'redrive: OK, {sum(r.equal for r in reports)} messages equal on '
                 f'{len(reports)} topic(s)')
    return '\n'.join(lines)


class _Collector:
    """Live outputs per topic, appended from subscription callbacks, awaited by the caller."""

    def __init__(self, topics: Sequence[str]) -> None:
        self.messages: Dict[str, List[Any]] = {t: [] for t in topics}
        self._condition = threading.Condition()

    def add(self, topic: str, message: Any) -> None:
        with self._condition:
            self.messages[topic].append(message)
            self._condition.notify_all()

    def count(self, topic: str, key: str) -> int:
        return sum(1 for m in self.messages[topic] if object_id(m) == key)

    def wait(self, wanted: Dict[Tuple[str, str], int], deadline: float) -> bool:
        """Wait until each (topic, object_id) has at least its count of messages."""
        with self._condition:
            while True:
                if all(self.count(t, k) >= n for (t, k), n in wanted.items()):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._condition.wait(min(left, 0.1))


def parse_args(argv: Optional[List[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='redrive', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='MCAP file (rosbag2 layout)')
    parser.add_argument('--topics-in', nargs='+', default=DEFAULT_INPUTS, metavar='TOPIC',
                        help='recorded topics to publish (default: %(default)s)')
    parser.add_argument('--compare', nargs='+', default=DEFAULT_COMPARED, metavar='TOPIC',
                        help='topics whose live outputs are compared (default: %(default)s)')
    parser.add_argument('--timeout', type=float, default=10.0, metavar='S',
                        help='[s] wait for the nodes on the graph, and for the outputs of each '
                             'input message (default: %(default)s)')
    parser.add_argument('--tolerance', type=float, default=Tolerance.relative, metavar='REL',
                        help='relative tolerance on numbers (default: %(default)s)')
    parser.add_argument('--abs-tolerance', type=float, default=Tolerance.absolute,
                        metavar='ABS', help='absolute tolerance on numbers (default: %(default)s)')
    args = parser.parse_args(argv)
    if args.timeout <= 0 or args.tolerance < 0 or args.abs_tolerance < 0:
        parser.error('--timeout must be > 0, --tolerance and --abs-tolerance >= 0')
    both = set(args.topics_in) & set(args.compare)
    if both:
        parser.error(f'a topic cannot be both published and compared: {sorted(both)}')
    return args


def _wait_for_graph(node: Any, publishers: Dict[str, Any], compared: Sequence[str],
                    timeout: float) -> List[str]:
    """Wait for subscribers to our inputs and publishers of the compared topics; return gaps."""
    deadline = time.monotonic() + timeout
    while True:
        gaps = [f'nobody subscribes to {t}' for t, p in publishers.items()
                if p.get_subscription_count() == 0]
        gaps += [f'nobody publishes {t}' for t in compared if node.count_publishers(t) == 0]
        if not gaps or time.monotonic() > deadline:
            return gaps
        time.sleep(0.05)


def drive(node: Any, inputs: List[Any], recorded: Dict[str, List[Any]],
          collector: _Collector, publishers: Dict[str, Any], timeout: float) -> None:
    """
    Publish each input (topic, message) and wait for its recorded outputs to come back.

    The k-th input of an object_id waits for the first k recorded outputs of that id on each
    topic of ``recorded``; outputs without an object_id are awaited after the last input.
    """
    seen: Dict[str, int] = {}
    for topic, message in inputs:
        key = object_id(message)
        seen[key] = seen.get(key, 0) + 1
        wanted = {}
        for out_topic, messages in recorded.items():
            n = min(seen[key], sum(1 for m in messages if object_id(m) == key)) if key else 0
            if n:
                wanted[(out_topic, key)] = n
        publishers[topic].publish(message)
        if not collector.wait(wanted, time.monotonic() + timeout):
            node.get_logger().warning(f'{key or topic}: not every output came back within '
                                      f'{timeout} s')
    anonymous = {(t, ''): n for t, messages in recorded.items()
                 for n in [sum(1 for m in messages if not object_id(m))] if n}
    if anonymous and not collector.wait(anonymous, time.monotonic() + timeout):
        node.get_logger().warning(f'not every output without an object_id came back within '
                                  f'{timeout} s')


def main(args=None) -> int:
    """Run redrive from the command line; return the exit code (0 equal, 1 mismatch, 2 error)."""
    from pegflex_executor.bag import message_class, read_bag
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from pegflex_common.qos import topic_qos
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rclpy.serialization import deserialize_message
    from rclpy.utilities import remove_ros_args

    options = parse_args(remove_ros_args(args if args is not None else sys.argv)[1:])
    try:
        bag = read_bag(options.bag, list(options.topics_in) + list(options.compare))
        tolerance = Tolerance(options.tolerance, options.abs_tolerance)
        types = bag.topics()
        absent = [t for t in list(options.topics_in) + list(options.compare) if t not in types]
        if absent:
            raise ValueError(f'{options.bag} has no messages on {", ".join(absent)}; it has '
                             f'{", ".join(sorted(read_bag(options.bag).topics()))}')
        classes = {t: message_class(n) for t, n in types.items()}
        decoded = [(m.topic, deserialize_message(m.data, classes[m.topic]))
                   for m in bag.messages]
    except (OSError, ValueError) as err:
        print(f'redrive: {err}', file=sys.stderr)
        return 2
    inputs = [(t, m) for t, m in decoded if t in options.topics_in]
    sent_ids = {object_id(m) for _, m in inputs}
    recorded = {t: [m for topic, m in decoded if topic == t and
                    (object_id(m) in sent_ids or not object_id(m))] for t in options.compare}

    rclpy.init(args=args)
    node = rclpy.create_node('redrive')
    collector = _Collector(options.compare)

    def qos(topic: str) -> QoSProfile:  # the cell's profile of the topic (pegflex_common.qos)
        return topic_qos(topic) or QoSProfile(depth=100)

    def live(topic: str) -> QoSProfile:
        # volatile even for a latched topic (/pegflex/outcome): only the outputs the scans sent
        # now cause may be compared, not the latched ones of earlier runs of the same object
        profile = qos(topic)
        profile.durability = DurabilityPolicy.VOLATILE
        return profile

    publishers = {t: node.create_publisher(classes[t], t, qos(t)) for t in options.topics_in}
    for t in options.compare:
        node.create_subscription(classes[t], t, lambda msg, t=t: collector.add(t, msg), live(t))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        gaps = _wait_for_graph(node, publishers, options.compare, options.timeout)
        for gap in gaps:
            node.get_logger().warning(f'{gap} after {options.timeout} s; outputs will be missing')
        silent = {t for t in options.compare if node.count_publishers(t) == 0}
        time.sleep(0.5)  # discovery seen; let the subscriptions match the live publishers
        node.get_logger().info(f'redrive ready: {len(inputs)} input messages on '
                               f'{", ".join(options.topics_in)}, comparing '
                               f'{", ".join(options.compare)}')
        drive(node, inputs, {t: m for t, m in recorded.items() if t not in silent},
              collector, publishers, options.timeout)
        time.sleep(0.2)  # late extras
        with collector._condition:
            live = {t: list(collector.messages[t]) for t in options.compare}
        reports = [compare_topic(t, recorded[t], [m for m in live[t] if object_id(m) in
                                                  sent_ids or not object_id(m)], tolerance)
                   for t in options.compare]
        print(format_report(reports), flush=True)
        return 0 if all(r.ok for r in reports) else 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        executor.shutdown()
        spinner.join(5)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
