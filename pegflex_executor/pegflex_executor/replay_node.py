# SPDX-License-Identifier: Apache-2.0
"""
replay: play an MCAP bag onto the graph with its original timing.

``replay BAG [--rate R] [--loop] [--start-offset S] [--topics T ...] [--delay D]
[--wait-subscribers TIMEOUT] [--quiet]``
publishes each recorded CDR message on its topic at its recorded time offset divided by the
rate, for bags written by ``recorder`` and by rosbag2 (or any writer of the ``ros2`` MCAP
profile). Like ``ros2 bag play``:

- QoS per topic, first found of: ``--qos-profile-overrides-path FILE`` (rosbag2's format, see
  bag_qos.py), the profile the bag recorded as offered (``offered_qos_profiles``: latched topics
  replay latched), the cell's profile of the topic (pegflex_common.qos.TOPIC_QOS), else
  reliable, volatile, keep last 100;
- topics whose message type is not installed are skipped, named in one warning, and the rest
  plays;
- service event topics (``<service>/_service_event``, ``pkg/srv/S_Event``) are played as the
  topics they were recorded as (what ``ros2 bag play`` does without
  ``--publish-service-requests``; no service is called), named in one INFO line.

Progress goes to the terminal (stderr). Exit 0 played, 1 unreadable bag, 2 bad arguments (a
bad overrides file included).
"""

import argparse
import signal
import sys
import threading
import time
from typing import Dict, List, Optional

from pegflex_common.qos import topic_qos
from pegflex_executor.bag import Bag, BagMessage, message_class, read_bag
from pegflex_executor.bag_qos import playback_qos, read_overrides
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

SERVICE_EVENT_SUFFIX = '/_service_event'


class Replayer(Node):

    def __init__(self, bag: Bag, overrides: Optional[Dict[str, QoSProfile]] = None,
                 **kwargs) -> None:
        super().__init__('replay', **kwargs)
        overrides = overrides or {}
        self._topic_publishers: Dict[str, object] = {}
        #: topic -> type name of the topics skipped because their type is not installed
        self.skipped: Dict[str, str] = {}
        #: topic -> the QoS it is published with
        self.qos: Dict[str, QoSProfile] = {}
        #: the service event topics played (as topics)
        self.service_events: List[str] = []
        for message in bag.messages:
            if message.topic in self._topic_publishers or message.topic in self.skipped:
                continue
            try:
                cls = message_class(message.type_name)
            except ValueError:  # as ros2 bag play: skip the topic, play the rest
                self.skipped[message.topic] = message.type_name
                continue
            try:
                qos = playback_qos(message.topic, message.qos_yaml, overrides,
                                   topic_qos(message.topic))
            except ValueError as err:  # a bag's unreadable QoS record: say so, play anyway
                qos = playback_qos(message.topic, '', overrides, topic_qos(message.topic))
                self.get_logger().warning(f'{err}; playing {message.topic} with '
                                          f'{qos.reliability.short_key}, '
                                          f'{qos.durability.short_key}, depth {qos.depth}')
            if message.topic.endswith(SERVICE_EVENT_SUFFIX):
                self.service_events.append(message.topic)
            self.qos[message.topic] = qos
            self._topic_publishers[message.topic] = self.create_publisher(
                cls, message.topic, qos)
        unused = sorted(set(overrides) - set(self.qos) - set(self.skipped))
        if unused:
            self.get_logger().warning('QoS overrides for topics this replay does not play: '
                                      + ', '.join(unused))

    def wait_for_subscribers(self, timeout: float,
                             stop: Optional[threading.Event] = None) -> bool:
        """Wait until every topic has a subscriber, at most ``timeout`` s or until ``stop``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
            if all(p.get_subscription_count() > 0 for p in self._topic_publishers.values()):
                return True
            time.sleep(0.05)
        return False

    def unsubscribed(self) -> List[str]:
        """Return the topics no subscription has matched (sorted)."""
        return sorted(t for t, p in self._topic_publishers.items()
                      if p.get_subscription_count() == 0)

    def wait_for_acks(self, timeout: float) -> bool:
        """Wait until reliable subscribers acknowledged everything (late matches resend)."""
        from rclpy.duration import Duration
        return all(p.wait_for_all_acked(Duration(seconds=timeout))
                   for p in self._topic_publishers.values())

    def publish(self, message: BagMessage) -> None:
        """Publish one recorded message, CDR bytes as they are (skipped topics: nothing)."""
        publisher = self._topic_publishers.get(message.topic)
        if publisher is None:
            return
        try:
            publisher.publish(message.data)
        except Exception:  # noqa: B902 - rclpy's RCLError once SIGINT shut the context down
            if self.context.ok():
                raise


def _wait_until(due: float, stop: threading.Event) -> bool:
    """
    Wait until the monotonic time ``due`` [s]; return True when ``stop`` was set first.

    The time left is read once per decision and that same value is waited: a second reading
    of the clock for the wait could already be past ``due`` and make the wait negative.
    """
    while not stop.is_set():
        left = due - time.monotonic()
        if left <= 0.0:
            return False
        stop.wait(min(0.05, left))
    return True


def play(node: Replayer, messages: List[BagMessage], rate: float, loop: bool,
         start_offset: float, quiet: bool, stop: threading.Event) -> int:
    """Publish the messages with their recorded timing; return how many were published."""
    if not messages:
        return 0
    first = messages[0].log_time + int(start_offset * 1e9)
    selected = [m for m in messages if m.log_time >= first]
    if not selected:
        return 0  # the offset is past the bag's end: nothing to play, even with --loop
    span = max((selected[-1].log_time - first) / 1e9, 1e-9) if selected else 0.0
    published = 0
    while not stop.is_set():
        started = time.monotonic()
        for i, message in enumerate(selected):
            due = started + (message.log_time - first) / 1e9 / rate
            if _wait_until(due, stop):
                break
            node.publish(message)
            published += 1
            if not quiet:
                offset = (message.log_time - first) / 1e9
                sys.stderr.write(f'\r[replay] {offset:8.3f} / {span:.3f} s  '
                                 f'{i + 1}/{len(selected)} messages')
                sys.stderr.flush()
        if not loop:
            break
    if not quiet:
        sys.stderr.write('\n')
    return published


def _spin(executor: SingleThreadedExecutor, stop: threading.Event) -> None:
    """Spin until the context is shut down (SIGINT: no traceback), then set ``stop``."""
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    finally:
        stop.set()


def parse_args(argv: Optional[List[str]]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='MCAP file')
    parser.add_argument('--rate', type=float, default=1.0, help='time factor (2 = twice as fast)')
    parser.add_argument('--loop', action='store_true', help='play again and again until stopped')
    parser.add_argument('--start-offset', type=float, default=0.0,
                        help='[s] skip this much of the bag from its first message')
    parser.add_argument('--topics', nargs='+', help='play only these topics')
    parser.add_argument('--delay', type=float, default=1.0,
                        help='[s] wait before playing, so subscribers can match')
    parser.add_argument('--wait-subscribers', type=float, default=0.0, metavar='TIMEOUT',
                        help='[s] after the delay, wait up to TIMEOUT until every topic has '
                             'a subscriber')
    parser.add_argument('--qos-profile-overrides-path', metavar='FILE',
                        help='YAML {topic: {reliability, durability, history, depth, ...}} '
                             "(ros2 bag play's format): the QoS to publish those topics with")
    parser.add_argument('--quiet', action='store_true',
                        help='no progress line (there is none unless stderr is a terminal)')
    args = parser.parse_args(argv)
    if args.rate <= 0 or min(args.start_offset, args.delay, args.wait_subscribers) < 0:
        parser.error('--rate must be > 0; --start-offset, --delay, --wait-subscribers >= 0')
    return args


def main(args=None) -> int:
    argv = remove_ros_args(args if args is not None else sys.argv)[1:]
    options = parse_args(argv)
    try:
        overrides = read_overrides(options.qos_profile_overrides_path) \
            if options.qos_profile_overrides_path else {}
    except ValueError as err:
        print(f'replay: {err}', file=sys.stderr)
        return 2
    try:
        bag = read_bag(options.bag, options.topics)
    except (OSError, ValueError) as err:
        print(f'replay: {err}', file=sys.stderr)
        return 1
    absent = sorted(set(options.topics or ()) - set(bag.topics()))
    if absent:          # a typo played nothing and exited 0
        print(f'replay: {options.bag} has no messages on {", ".join(absent)}; it has '
              f'{", ".join(sorted(read_bag(options.bag).topics()))}', file=sys.stderr)
        return 1
    if bag.truncated:
        print(f'replay: {options.bag} ends early (no summary, e.g. a killed recorder); '
              f'playing its {len(bag.messages)} readable messages', file=sys.stderr)
    # SIGINT and SIGTERM only set ``stop``: the main thread publishes, and rclpy's own handler
    # would shut the context down from its signal thread in the middle of a publish (a
    # segfault, 1 stop in ~10 under load); stopping here, in order, cannot race.
    stop = threading.Event()
    interrupted = threading.Event()

    def on_signal(signum, frame):
        interrupted.set()
        stop.set()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    node = Replayer(bag, overrides)
    if node.skipped:
        node.get_logger().warning(
            'skipping topics whose message type is not installed: ' + ', '.join(
                f'{topic} ({type_name})' for topic, type_name in sorted(node.skipped.items())))
    if node.service_events:
        node.get_logger().info('playing service event topics as topics (no service is '
                               'called): ' + ', '.join(sorted(node.service_events)))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # the spin ends when the executor is shut down below, or the context is shut down by
    # someone else; the main thread waits on ``stop`` between messages
    spinner = threading.Thread(target=_spin, args=(executor, stop), daemon=True)
    spinner.start()
    published = 0
    try:
        stop.wait(options.delay)
        if options.wait_subscribers > 0 and not stop.is_set() and \
                not node.wait_for_subscribers(options.wait_subscribers, stop):
            node.get_logger().warning(f'no subscriber after {options.wait_subscribers:g} s on '
                                      f'{", ".join(node.unsubscribed())}; playing anyway')
        if not stop.is_set():
            node.get_logger().info(f'replay ready: {len(bag.messages)} messages on '
                                   f'{len(bag.topics())} topics from {options.bag}')
        # the progress line rewrites itself with '\r': on a terminal only (in a log file it
        # was one line of every update)
        published = play(node, bag.messages, options.rate, options.loop,
                         options.start_offset, options.quiet or not sys.stderr.isatty(), stop)
        if interrupted.is_set() or not node.context.ok():
            print(f'replay: stopped, published {published} messages', file=sys.stderr)
        else:
            if not node.wait_for_acks(5.0):
                node.get_logger().warning('some subscribers did not acknowledge every message')
            node.get_logger().info(f'replay done: published {published} messages')
    except (KeyboardInterrupt, ExternalShutdownException):
        stop.set()
    finally:
        executor.shutdown()
        spinner.join(5)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
