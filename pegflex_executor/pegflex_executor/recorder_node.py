# SPDX-License-Identifier: Apache-2.0
"""
recorder: write the cell's topics to an MCAP bag that rosbag2 reads (see bag.py).

Topics are discovered on the graph every ``discovery_period`` and recorded when their name
matches one of the ``topics`` regular expressions. Subscriptions are raw: the CDR bytes go to
the file untouched. The bag is closed with its summary on SIGINT; a killed recorder leaves a
file readable up to the last chunk (closed at least every ``flush_period``), which ``recover``
completes. Each topic's channel keeps its publishers' offered QoS as rosbag2 does
(``offered_qos_profiles``), so replay (and ``ros2 bag play``) publish latched topics latched.
The cell's topics are subscribed with the cell's history and depth of them
(pegflex_common.qos), durability and reliability matched to their publishers. A truncated
bag found at ``output`` when the recorder starts is recovered to ``<output>.recovered.mcap``
(see recover.py) before the output is written afresh.
"""

import os
import re
import time
from typing import Dict, List, Optional

from pegflex_common.executor import run_node, validate_start_parameters
from pegflex_common.qos import topic_qos
from pegflex_executor.bag import BagWriter, message_class
from pegflex_executor.bag_qos import offered_qos_yaml
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

DEFAULT_TOPICS = ['/pegflex/.*', '/joint_states']


class Recorder(Node):

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        self.declare_parameter('output', '', ParameterDescriptor(
            description='MCAP file to write; empty = pegflex_<UTC time>.mcap in the cwd',
            read_only=True))
        self.declare_parameter('topics', DEFAULT_TOPICS, ParameterDescriptor(
            description='regular expressions; a topic is recorded when one matches its '
                        'whole name', read_only=True))
        period = FloatingPointRange(from_value=0.01, to_value=3600.0)
        self.declare_parameter('discovery_period', 0.5, ParameterDescriptor(
            description='[s] how often the graph is scanned for new topics (takes effect when '
                        'set at run time)', floating_point_range=[period]))
        self.declare_parameter('flush_period', 1.0, ParameterDescriptor(
            description='[s] the open chunk is written at least this often (takes effect '
                        'when set at run time)', floating_point_range=[period]))
        validate_start_parameters(self, self._validate_parameters)
        output = self.get_parameter('output').value or \
            time.strftime('pegflex_%Y%m%dT%H%M%SZ.mcap', time.gmtime())
        patterns: List[str] = list(self.get_parameter('topics').value)
        self._patterns = [re.compile(p) for p in patterns]
        if os.path.exists(output):
            self._keep_previous(output)
        self._writer = BagWriter(output, flush_period=self.get_parameter('flush_period').value)
        self._recorded: Dict[str, object] = {}
        self._timer = self.create_timer(self.get_parameter('discovery_period').value,
                                        self._discover)
        self._flush_timer = self.create_timer(self.get_parameter('flush_period').value / 2,
                                              self._writer.flush_if_due)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._discover()
        self.get_logger().info(f'recorder ready: writing {output}, topics {patterns}')

    @staticmethod
    def _validate_parameters(parameters) -> SetParametersResult:
        """Check that the topic patterns are regular expressions (the periods have ranges)."""
        for p in parameters:
            if p.name == 'topics':
                for pattern in p.value:
                    try:
                        re.compile(pattern)
                    except re.error as err:
                        return SetParametersResult(successful=False, reason=(
                            f'topics: {pattern!r} is not a regular expression: {err}'))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        """Run-time changes of the periods take effect at once (the next tick uses them)."""
        # a new timer, whose first call is one new period from now (not one old period from
        # the last call: 1 h -> 0.1 s must not wait out the hour)
        for p in parameters:
            if p.name == 'flush_period':
                self._writer.flush_period = p.value
                self.destroy_timer(self._flush_timer)
                self._flush_timer = self.create_timer(p.value / 2, self._writer.flush_if_due)
                self._writer.flush_if_due()
            elif p.name == 'discovery_period':
                self.destroy_timer(self._timer)
                self._timer = self.create_timer(p.value, self._discover)
        names = {p.name for p in parameters} & {'flush_period', 'discovery_period'}
        if names:
            self.get_logger().info('now ' + ', '.join(
                f'{n} {self.get_parameter(n).value} s' for n in sorted(names)))

    def _keep_previous(self, path: str) -> None:
        """Recover a truncated bag left at ``path`` (a killed run) before it is overwritten."""
        from pegflex_executor.recover import free_output, is_complete, recover_bag
        if is_complete(path):
            self.get_logger().warning(f'overwriting the complete bag {path}')
            return
        result = recover_bag(path, free_output(path))
        if result.output is None:
            self.get_logger().warning(f'overwriting {path}: nothing readable ({result.error})')
        else:
            self.get_logger().warning(f'{path} was a truncated bag: recovered {result.total} '
                                      f'messages to {result.output} before overwriting it')

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or not any(p.fullmatch(topic) for p in self._patterns):
                continue
            if not self.get_publishers_info_by_topic(topic):
                continue  # only subscribers so far: wait for a publisher to match its QoS
            type_name = types[0]
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            try:
                cls = message_class(type_name)
                self._writer.add_topic(topic, type_name, offered_qos_yaml(offered))
            except (ValueError, OSError) as err:
                self.get_logger().warning(f'not recording {topic}: {err}')
                self._recorded[topic] = None
                continue
            qos = self._qos_for(topic)
            self._recorded[topic] = self.create_subscription(
                cls, topic, lambda data, t=topic: self._on_message(t, data), qos, raw=True)
            self.get_logger().info(f'recording {topic} [{type_name}]')

    def _qos_for(self, topic: str) -> QoSProfile:
        """
        Return the subscription QoS: the cell's profile of the topic, matched to its publishers.

        History and depth are the cell's (pegflex_common.qos.TOPIC_QOS; else keep last 100).
        Durability and reliability follow the publishers, as rosbag2 does: transient local
        when they all latch (a latched subscriber would not match a volatile publisher), best
        effort when any of them is.
        """
        base = topic_qos(topic) or QoSProfile(depth=100)
        qos = QoSProfile(history=base.history, depth=base.depth)
        infos = self.get_publishers_info_by_topic(topic)
        if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                         for i in infos):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        return qos

    def _on_message(self, topic: str, data: bytes) -> None:
        self._writer.write(topic, data, time.time_ns())

    def close(self) -> Optional[str]:
        """Write the bag's summary; return its path."""
        self._writer.close()
        self.get_logger().info(f'wrote {self._writer.messages} messages to {self._writer.path}')
        return self._writer.path


def main(args=None) -> int:
    """Run the recorder until shutdown; the bag is finished on the way out (2: refused)."""
    return run_node(Recorder, args=args)


if __name__ == '__main__':
    main()
