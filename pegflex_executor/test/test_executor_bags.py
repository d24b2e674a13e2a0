# SPDX-License-Identifier: Apache-2.0
"""
MCAP bags: schemas, write/read, independent readers and writers, record/replay, recover.

The independent readers are rosbags and mcap's own indexed reader; replay's timing is played
a hundred times under CPU load.
"""

import functools
import hashlib
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from conftest import wait_until
from pegflex_common.qos import LATCHED_EVENTS
from pegflex_executor import bag, bag_qos
from pegflex_msgs.msg import CellStatus, ScannedObject
import pytest
from rclpy.qos import DurabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String

DEPENDENCIES = ['std_msgs/Header', 'builtin_interfaces/Time', 'shape_msgs/Mesh',
                'shape_msgs/MeshTriangle', 'geometry_msgs/Point', 'pegflex_msgs/Material',
                'geometry_msgs/Vector3']


def test_schema_has_every_dependency_once():
    text = bag.schema_text('pegflex_msgs/msg/ScannedObject')
    assert text.startswith('# One object as the 3D scanner saw it')
    for dep in DEPENDENCIES:
        assert text.count(f'\n{bag.SEPARATOR}\nMSG: {dep}\n') == 1, dep
    assert text.count('MSG: ') == len(DEPENDENCIES)


def test_schema_is_parsed_by_an_independent_reader():
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(bag.schema_text('pegflex_msgs/msg/CellStatus'),
                                      'pegflex_msgs/msg/CellStatus'))
    sent = CellStatus(object_id='strip_80', stage='plan', message='cp found')
    sent.header.stamp.sec = 7
    decoded = store.deserialize_cdr(serialize_message(sent), 'pegflex_msgs/msg/CellStatus')
    assert (decoded.object_id, decoded.stage, decoded.message) == ('strip_80', 'plan', 'cp found')
    assert decoded.header.stamp.sec == 7


def test_write_read_round_trip(tmp_path):
    path = str(tmp_path / 'a.mcap')
    writer = bag.BagWriter(path)
    writer.add_topic('/pegflex/scan', 'pegflex_msgs/msg/ScannedObject')
    writer.add_topic('/chatter', 'std_msgs/msg/String')
    sent = []
    for i in range(20):
        scan = ScannedObject(object_id=f'obj-{i}', grasp_depth=0.001 * i)
        writer.write('/pegflex/scan', serialize_message(scan), 1_000_000_000 + i * 1000)
        writer.write('/chatter', serialize_message(String(data=str(i))), 1_000_000_500 + i * 1000)
        sent.append(scan)
    writer.close()
    read = bag.read_bag(path)
    assert not read.truncated
    assert read.topics() == {'/pegflex/scan': 'pegflex_msgs/msg/ScannedObject',
                             '/chatter': 'std_msgs/msg/String'}
    scans = [deserialize_message(m.data, ScannedObject) for m in read.messages
             if m.topic == '/pegflex/scan']
    assert scans == sent
    assert [m.log_time for m in read.messages] == sorted(m.log_time for m in read.messages)
    only = bag.read_bag(path, topics=['/chatter'])
    assert [deserialize_message(m.data, String).data for m in only.messages] == \
        [str(i) for i in range(20)]


def test_truncated_file_reads_up_to_its_last_chunk(tmp_path):
    path = str(tmp_path / 'cut.mcap')
    writer = bag.BagWriter(path, flush_period=3600.0)
    writer.add_topic('/chatter', 'std_msgs/msg/String')
    for i in range(10):
        writer.write('/chatter', serialize_message(String(data=f'a{i}')), 10 + i)
    writer.flush()  # chunk 1 is on disk
    for i in range(10):
        writer.write('/chatter', serialize_message(String(data=f'b{i}')), 100 + i)
    writer.flush()
    size = len(open(path, 'rb').read())
    for i in range(10):
        writer.write('/chatter', serialize_message(String(data=f'c{i}')), 200 + i)
    writer.flush()
    data = open(path, 'rb').read()
    cut = tmp_path / 'cut2.mcap'
    cut.write_bytes(data[:size + (len(data) - size) // 2])  # the third chunk half written
    read = bag.read_bag(str(cut))
    assert read.truncated
    assert [deserialize_message(m.data, String).data for m in read.messages] == \
        [f'a{i}' for i in range(10)] + [f'b{i}' for i in range(10)]


def test_rejects_a_file_that_is_not_a_bag(tmp_path):
    path = tmp_path / 'x.mcap'
    path.write_bytes(b'not an mcap file at all')
    with pytest.raises(ValueError, match='not an MCAP file'):
        bag.read_bag(str(path))


def _collect(ros_client, msg_type, topic, qos=100):
    received = []
    ros_client.node.create_subscription(msg_type, topic, received.append, qos)
    return received


_wait_until = functools.partial(wait_until, timeout=30.0)


def test_record_then_replay_message_by_message(spawn, ros_exe, ros_client, tmp_path):
    path = tmp_path / 'run.mcap'
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={path}', '-p', 'discovery_period:=0.1')
    recorder.wait_for_output('recorder ready')
    publisher = ros_client.node.create_publisher(CellStatus, '/pegflex/cell_status',
                                                 LATCHED_EVENTS)
    assert _wait_until(lambda: publisher.get_subscription_count() > 0), recorder.output()
    sent = [CellStatus(object_id=f'obj-{i}', stage='plan', message=f'step {i}')
            for i in range(30)]
    for msg in sent:
        publisher.publish(msg)
        time.sleep(0.01)
    from rclpy.duration import Duration
    assert publisher.wait_for_all_acked(Duration(seconds=30))  # the recorder has them all
    assert recorder.stop(signal.SIGINT) == 0, recorder.output()
    recorded = bag.read_bag(str(path))
    assert not recorded.truncated
    assert [deserialize_message(m.data, CellStatus) for m in recorded.messages
            if m.topic == '/pegflex/cell_status'] == sent
    # the publisher's offered QoS is kept as rosbag2 keeps it: the topic replays latched
    offered = bag_qos.offered_profiles(recorded.messages[0].qos_yaml, 'cell_status')
    assert [p.durability for p in offered] == [DurabilityPolicy.TRANSIENT_LOCAL]
    ros_client.node.destroy_publisher(publisher)

    received = _collect(ros_client, CellStatus, '/pegflex/cell_status', LATCHED_EVENTS)
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(path), '--rate', '4',
                   '--delay', '0.2', '--wait-subscribers', '30', '--quiet')
    assert _wait_until(lambda: len(received) >= len(sent)), replay.output()
    assert received == sent
    replay.popen.wait(30)
    assert 'published 30 messages' in replay.output()


def test_killed_recorder_leaves_a_readable_bag(spawn, ros_exe, ros_client, tmp_path):
    path = tmp_path / 'killed.mcap'
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={path}', '-p', 'discovery_period:=0.1',
                     '-p', 'flush_period:=0.2')
    recorder.wait_for_output('recorder ready')
    publisher = ros_client.node.create_publisher(String, '/pegflex/test_chatter', 100)
    assert _wait_until(lambda: publisher.get_subscription_count() > 0), recorder.output()
    for i in range(20):
        publisher.publish(String(data=str(i)))
        time.sleep(0.02)
    # everything above in closed chunks on disk (the recorder's flush timer, 0.2 s)
    assert _wait_until(lambda: len(bag.read_bag(str(path)).messages) >= 20), recorder.output()
    publisher.publish(String(data='late'))
    recorder.stop(signal.SIGKILL)
    read = bag.read_bag(str(path))
    assert read.truncated
    assert [deserialize_message(m.data, String).data for m in read.messages][:20] == \
        [str(i) for i in range(20)]


def test_replays_a_bag_written_by_rosbags(spawn, ros_exe, ros_client, tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    Text = store.types['std_msgs/msg/String']
    out = tmp_path / 'theirs'
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/pegflex/their_chatter', Text.__msgtype__,
                                     typestore=store)
        for i in range(15):
            writer.write(conn, 5_000_000_000 + i * 10_000_000,
                         store.serialize_cdr(Text(data=f'm{i}'), Text.__msgtype__))
    mcap_file = next(out.glob('*.mcap'))
    received = _collect(ros_client, String, '/pegflex/their_chatter')
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(mcap_file), '--delay', '0.2',
                   '--wait-subscribers', '30', '--quiet')
    assert _wait_until(lambda: len(received) >= 15), replay.output()
    assert [m.data for m in received] == [f'm{i}' for i in range(15)]


def test_replay_skips_a_topic_whose_type_is_not_installed(spawn, ros_exe, ros_client,
                                                          tmp_path):
    """As ros2 bag play: one warning naming the topic and its type, the rest plays."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, get_types_from_msg, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg('int32 value', 'pegflex_nowhere/msg/Unknown'))
    Text, Unknown = store.types['std_msgs/msg/String'], store.types['pegflex_nowhere/msg/Unknown']
    out = tmp_path / 'mixed'
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        known = writer.add_connection('/pegflex/known', Text.__msgtype__, typestore=store)
        other = writer.add_connection('/pegflex/unknown', Unknown.__msgtype__, typestore=store)
        for i in range(10):
            t = 5_000_000_000 + i * 10_000_000
            writer.write(other, t, store.serialize_cdr(Unknown(value=i), Unknown.__msgtype__))
            writer.write(known, t + 1, store.serialize_cdr(Text(data=f'k{i}'), Text.__msgtype__))
    received = _collect(ros_client, String, '/pegflex/known')
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(next(out.glob('*.mcap'))),
                   '--delay', '0.2', '--wait-subscribers', '30', '--quiet')
    assert _wait_until(lambda: len(received) >= 10), replay.output()
    assert [m.data for m in received] == [f'k{i}' for i in range(10)]
    assert replay.popen.wait(60) == 0, replay.output()
    assert ('skipping topics whose message type is not installed: /pegflex/unknown '
            '(pegflex_nowhere/msg/Unknown)') in replay.output()
    assert 'Traceback' not in replay.output()


def _write_mcap(path, channels, count=5, period_ns=100_000_000):
    """
    Write an MCAP bag as rosbag2 lays it out, with the mcap library alone.

    ``channels``: (topic, type name, schema text, CDR bytes, offered_qos_profiles YAML); each
    topic gets ``count`` messages ``period_ns`` apart. Types need not be installed here.
    """
    from mcap.writer import Writer
    with open(path, 'wb') as f:
        writer = Writer(f)
        writer.start(profile='ros2', library='pegflex test')
        ids = []
        for topic, type_name, schema, _, qos_yaml in channels:
            schema_id = writer.register_schema(type_name, 'ros2msg', schema.encode())
            ids.append(writer.register_channel(topic, 'cdr', schema_id,
                                               {'offered_qos_profiles': qos_yaml}))
        for i in range(count):
            for channel_id, (_, _, _, data, _) in zip(ids, channels):
                t = 5_000_000_000 + i * period_ns + channel_id
                writer.add_message(channel_id, log_time=t, data=data, publish_time=t,
                                   sequence=i)
        writer.finish()


#: offered_qos_profiles as rosbag2 (Jazzy) writes them for a latched publisher
LATCHED_OFFER = """- history: unknown
  depth: 0
  reliability: reliable
  durability: transient_local
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false
"""


def test_replay_plays_like_ros2_bag_play(spawn, ros_exe, ros_client, tmp_path):
    """
    An uninstalled type is skipped with one warning; QoS from overrides and the bag's offers.

    test_msgs is not installed here (the type of rosbag2's own test bags); /pegflex/latched
    was recorded as offered transient local, /pegflex/plain with no QoS record and an override
    to best effort + transient local; a service event topic plays as a topic.
    """
    import importlib.util
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger
    assert importlib.util.find_spec('test_msgs') is None, 'the test needs an uninstalled type'
    path = tmp_path / 'mixed.mcap'
    _write_mcap(path, [
        ('/pegflex/test_empty', 'test_msgs/msg/Empty', '', b'\x00\x01\x00\x00\x00', ''),
        ('/pegflex/latched', 'std_msgs/msg/String', 'string data',
         serialize_message(String(data='latched')), LATCHED_OFFER),
        ('/pegflex/plain', 'std_msgs/msg/String', 'string data',
         serialize_message(String(data='plain')), ''),
        ('/pegflex/probe/_service_event', 'std_srvs/srv/Trigger_Event', '',
         serialize_message(Trigger.Event()), ''),
    ])
    overrides = tmp_path / 'overrides.yaml'
    overrides.write_text('/pegflex/plain:\n  reliability: best_effort\n'
                         '  durability: transient_local\n  history: keep_last\n  depth: 5\n')
    latched = _collect(ros_client, String, '/pegflex/latched',
                       QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    plain = _collect(ros_client, String, '/pegflex/plain',
                     QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    events = _collect(ros_client, Trigger.Event, '/pegflex/probe/_service_event')
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(path), '--loop', '--quiet',
                   '--delay', '0.2', '--wait-subscribers', '30',
                   '--qos-profile-overrides-path', str(overrides))
    assert _wait_until(lambda: len(latched) >= 5 and len(events) >= 5 and plain), \
        replay.output()
    assert {m.data for m in latched} == {'latched'} and {m.data for m in plain} == {'plain'}

    def offered(topic):
        infos = [i for i in ros_client.node.get_publishers_info_by_topic(topic)
                 if i.node_name == 'replay']
        return infos[0].qos_profile if infos else None

    assert _wait_until(lambda: offered('/pegflex/plain') is not None), replay.output()
    assert offered('/pegflex/latched').durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert offered('/pegflex/latched').reliability == ReliabilityPolicy.RELIABLE
    assert offered('/pegflex/plain').durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert offered('/pegflex/plain').reliability == ReliabilityPolicy.BEST_EFFORT
    assert replay.stop() == 0
    output = replay.output()
    assert output.count('not installed') == 1, output
    assert ('skipping topics whose message type is not installed: /pegflex/test_empty '
            '(test_msgs/msg/Empty)') in output
    assert 'playing service event topics as topics (no service is called): ' \
           '/pegflex/probe/_service_event' in output
    assert 'Traceback' not in output


def test_replay_refuses_a_bad_qos_overrides_file(ros_exe, tmp_path):
    path = tmp_path / 'one.mcap'
    _write_mcap(path, [('/pegflex/plain', 'std_msgs/msg/String', 'string data',
                        serialize_message(String(data='x')), '')], count=1)
    overrides = tmp_path / 'bad.yaml'
    overrides.write_text('/pegflex/plain:\n  durability: forever\n')
    run = subprocess.run([ros_exe('pegflex_executor', 'replay'), str(path),
                          '--qos-profile-overrides-path', str(overrides)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    assert f"replay: QoS overrides {overrides}: /pegflex/plain: durability 'forever' is not " \
           'one of' in run.stderr
    assert 'transient_local' in run.stderr and 'Traceback' not in run.stderr


def test_qos_records_and_overrides_read_as_rosbag2_writes_them():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    back, = bag_qos.offered_profiles(bag_qos.offered_qos_yaml([profile]), 'round trip')
    assert (back.depth, back.reliability, back.durability) == \
        (7, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)
    # Humble's bags: the rmw enum integers (reliability 2 = best effort, durability 1 = latched)
    humble, = bag_qos.offered_profiles('- {history: 3, depth: 0, reliability: 2, '
                                       'durability: 1}', 'humble')
    assert humble.reliability == ReliabilityPolicy.BEST_EFFORT
    assert humble.durability == DurabilityPolicy.TRANSIENT_LOCAL
    # precedence: override > the bag's offer (reliability, durability) > the cell's profile
    played = bag_qos.playback_qos('/pegflex/cell_status', '', {}, LATCHED_EVENTS)
    assert (played.durability, played.depth) == (DurabilityPolicy.TRANSIENT_LOCAL, 100)
    played = bag_qos.playback_qos('/x', LATCHED_OFFER, {})
    assert played.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert (played.history, played.depth) == (HistoryPolicy.KEEP_LAST, 100)  # not 'unknown'
    assert bag_qos.playback_qos('/x', LATCHED_OFFER, {'/x': profile}) is profile
    with pytest.raises(ValueError, match="unknown QoS policy 'durabilty'"):
        bag_qos.profile_from_dict({'durabilty': 'volatile'}, 'typo')


@pytest.mark.parametrize('override, reason', [
    ('flush_period:=-1.0', 'Parameter flush_period out of range'),
    ("topics:=['(unclosed']", "topics: '(unclosed' is not a regular expression"),
])
def test_recorder_refuses_a_bad_start_up_parameter_in_one_line(spawn, ros_exe, tmp_path,
                                                               override, reason):
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={tmp_path / "r.mcap"}', '-p', override)
    assert recorder.popen.wait(60) == 2, recorder.output()
    fatal = [line for line in recorder.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and 'invalid start-up parameter: ' in fatal[0], fatal
    assert reason in fatal[0]
    assert 'Traceback' not in recorder.output()
    assert not (tmp_path / 'r.mcap').exists()


def test_recorder_flush_period_set_at_run_time_takes_effect(spawn, ros_exe, ros_client,
                                                            tmp_path):
    """Started with an hour between flushes, set to 0.1 s: the chunk reaches the disk."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    path = tmp_path / 'live.mcap'
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={path}', '-p', 'discovery_period:=0.1',
                     '-p', 'flush_period:=3600.0')
    recorder.wait_for_output('recorder ready')
    publisher = ros_client.node.create_publisher(String, '/pegflex/test_flush', 100)
    assert _wait_until(lambda: publisher.get_subscription_count() > 0), recorder.output()
    for i in range(5):
        publisher.publish(String(data=str(i)))
    from rclpy.duration import Duration
    assert publisher.wait_for_all_acked(Duration(seconds=30))  # the recorder holds them

    def on_disk():  # messages readable from the file (nothing at all is flushed at first)
        return len(bag.read_bag(str(path)).messages) if path.stat().st_size else 0

    assert on_disk() == 0  # in the open chunk, not on disk yet
    client = ros_client.node.create_client(SetParameters, '/recorder/set_parameters')
    result = ros_client.call(client, SetParameters.Request(parameters=[Parameter(
        name='flush_period', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=0.1))])).results[0]
    assert result.successful, result.reason
    assert _wait_until(lambda: on_disk() == 5), recorder.output()
    assert 'now flush_period 0.1 s' in recorder.output()
    refused = ros_client.call(client, SetParameters.Request(parameters=[Parameter(
        name='flush_period', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=-1.0))])).results[0]
    assert not refused.successful and 'out of range' in refused.reason


FEEDBACK_TOPIC = '/pegflex/execute_insertion/_action/feedback'
FEEDBACK_TYPE = 'pegflex_msgs/action/ExecuteInsertion_FeedbackMessage'


def test_action_messages_resolve_and_their_schema_is_parsed_by_an_independent_reader():
    from pegflex_msgs.action import ExecuteInsertion
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores
    assert bag.message_class(FEEDBACK_TYPE) is ExecuteInsertion.Impl.FeedbackMessage
    assert bag.message_class('pegflex_msgs/action/ExecuteInsertion_Goal') is \
        ExecuteInsertion.Goal
    with pytest.raises(ValueError, match='not installed'):
        bag.message_class('pegflex_msgs/action/NoSuchAction_FeedbackMessage')
    text = bag.schema_text(FEEDBACK_TYPE)
    assert text.startswith('unique_identifier_msgs/UUID goal_id\n'
                           'pegflex_msgs/ExecuteInsertion_Feedback feedback\n')
    assert text.count('MSG: ') == 2
    assert f'{bag.SEPARATOR}\nMSG: pegflex_msgs/ExecuteInsertion_Feedback\nfloat32 progress' \
        in text
    # the goal's section of the .action file, with every message it uses
    goal = bag.schema_text('pegflex_msgs/action/ExecuteInsertion_Goal')
    assert 'InsertionTrajectory trajectory' in goal and '---' not in goal
    assert 'MSG: pegflex_msgs/InsertionTrajectory\n' in goal
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, FEEDBACK_TYPE))
    sent = ExecuteInsertion.Impl.FeedbackMessage()
    sent.goal_id.uuid = list(range(16))
    sent.feedback.progress, sent.feedback.clearance = 0.25, 0.003
    decoded = store.deserialize_cdr(serialize_message(sent), FEEDBACK_TYPE)
    assert list(decoded.goal_id.uuid) == list(range(16))
    assert (decoded.feedback.progress, decoded.feedback.clearance) == (0.25, 0.003)


def test_action_feedback_is_recorded_read_back_and_replayed(spawn, ros_exe, ros_client,
                                                            tmp_path):
    from pegflex_msgs.action import ExecuteInsertion
    from pegflex_executor.coordinator_node import SerialisedActionClient as ActionClient
    from rclpy.action import ActionServer
    progress = [0.2, 0.4, 0.6, 0.8, 1.0]

    def execute(handle):
        for p in progress:
            handle.publish_feedback(ExecuteInsertion.Feedback(progress=p, clearance=p * 1e-3))
            time.sleep(0.02)
        handle.succeed()
        return ExecuteInsertion.Result(success=True)

    node = ros_client.node
    # the node holds it (RosClient.close destroys it, where nothing spins)
    ActionServer(node, ExecuteInsertion, '/pegflex/execute_insertion', execute)
    path = tmp_path / 'action.mcap'
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={path}', '-p', 'discovery_period:=0.1')
    recorder.wait_for_output(f'recording {FEEDBACK_TOPIC} [{FEEDBACK_TYPE}]', timeout=30)
    assert _wait_until(lambda: node.count_subscribers(FEEDBACK_TOPIC) > 0), recorder.output()
    client = ActionClient(node, ExecuteInsertion, '/pegflex/execute_insertion')
    assert client.wait_for_server(timeout_sec=30)
    handle = ros_client.wait(client.send_goal_async(ExecuteInsertion.Goal()), 30)
    assert ros_client.wait(handle.get_result_async(), 30).result.success
    time.sleep(0.5)
    assert recorder.stop(signal.SIGINT) == 0, recorder.output()
    assert 'not recording' not in recorder.output(), recorder.output()
    recorded = bag.read_bag(str(path), topics=[FEEDBACK_TOPIC])
    assert recorded.topics() == {FEEDBACK_TOPIC: FEEDBACK_TYPE}
    messages = [deserialize_message(m.data, ExecuteInsertion.Impl.FeedbackMessage)
                for m in recorded.messages]
    assert [m.feedback.progress for m in messages] == pytest.approx(progress)
    assert all(bytes(m.goal_id.uuid) == bytes(handle.goal_id.uuid) for m in messages)

    received = _collect(ros_client, ExecuteInsertion.Impl.FeedbackMessage, FEEDBACK_TOPIC)
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(path), '--topics', FEEDBACK_TOPIC,
                   '--delay', '0.2', '--wait-subscribers', '30', '--quiet')
    assert _wait_until(lambda: len(received) >= len(progress)), replay.output()
    assert received == messages
    replay.popen.wait(30)
    assert replay.popen.returncode == 0, replay.output()


def test_replay_timing_survives_a_hundred_runs_under_cpu_load(spawn, context, tmp_path):
    """The play loop never computes a negative sleep, however late the process is woken."""
    from pegflex_executor.replay_node import play, Replayer
    path = str(tmp_path / 'short.mcap')
    writer = bag.BagWriter(path)
    writer.add_topic('/pegflex/test_timing', 'std_msgs/msg/String')
    for i in range(40):  # 0.1 .. 1.9 ms apart: waits of 1 .. 19 us at --rate 100
        writer.write('/pegflex/test_timing', serialize_message(String(data=str(i))),
                     1_000_000_000 + i * 1_000_000 + (i % 19) * 100_000)
    writer.close()
    recorded = bag.read_bag(path)
    load = [spawn(sys.executable, '-c', 'while True: pass') for _ in range(2)]
    node = Replayer(recorded, context=context)
    try:
        for run in range(100):
            assert play(node, recorded.messages, 100.0, False, 0.0, True,
                        threading.Event()) == 40, f'run {run}'
        assert all(p.popen.poll() is None for p in load)  # the load ran beside every run
    finally:
        node.destroy_node()
        for p in load:      # SIGTERM: a job started in the background inherits SIGINT ignored,
            p.stop(signal.SIGTERM)    # and the teardown's SIGINT then waited 15 s for each


def _indexed_messages(path):
    """(topic, log time, CDR bytes) of a bag as mcap's indexed reader and rosbags see it."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    with open(path, 'rb') as f:
        theirs = [(channel.topic, message.log_time, bytes(message.data))
                  for _, channel, message in make_reader(f).iter_messages()]
    with Reader(Path(path)) as reader:
        rosbags = [(connection.topic, timestamp, bytes(data))
                   for connection, timestamp, data in reader.messages()]
    return theirs, rosbags


def _refused_by_indexed_readers(path):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    with pytest.raises(Exception):
        with open(path, 'rb') as f:
            list(make_reader(f).iter_messages())
    with pytest.raises(Exception):
        with Reader(Path(path)) as reader:
            list(reader.messages())


def _run_recover(ros_exe, *args):
    return subprocess.run([ros_exe('pegflex_executor', 'recover'), *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def test_recover_keeps_every_readable_message_of_a_killed_recorder(spawn, ros_exe, ros_client,
                                                                   tmp_path):
    path = tmp_path / 'killed.mcap'
    recorder = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                     '-p', f'output:={path}', '-p', 'discovery_period:=0.1',
                     '-p', 'flush_period:=0.3')
    recorder.wait_for_output('recorder ready')
    chatter = ros_client.node.create_publisher(String, '/pegflex/test_chatter', 100)
    status = ros_client.node.create_publisher(CellStatus, '/pegflex/cell_status',
                                              LATCHED_EVENTS)
    assert _wait_until(lambda: chatter.get_subscription_count() > 0 and
                       status.get_subscription_count() > 0), recorder.output()
    for i in range(80):  # 1.6 s: several closed chunks, then an open one when it is killed
        chatter.publish(String(data=str(i)))
        status.publish(CellStatus(object_id=f'obj-{i}', stage='plan'))
        time.sleep(0.02)
    recorder.stop(signal.SIGKILL)
    _refused_by_indexed_readers(path)
    readable = bag.read_bag(str(path))
    assert readable.truncated and readable.messages
    before = hashlib.sha256(path.read_bytes()).hexdigest()

    run = _run_recover(ros_exe, path)
    assert run.returncode == 0, run.stdout + run.stderr
    print(run.stdout)
    fixed = tmp_path / 'killed.recovered.mcap'
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before  # the input untouched
    expected = sorted((m.topic, m.log_time, m.data) for m in readable.messages)
    theirs, rosbags = _indexed_messages(fixed)
    assert sorted(theirs) == expected and sorted(rosbags) == expected
    per_topic = {t: sum(1 for m in readable.messages if m.topic == t) for t in readable.topics()}
    for topic, count in per_topic.items():
        assert f'  {topic}: {count}\n' in run.stdout + '\n', run.stdout
    print(f'kept {len(theirs)} of {len(readable.messages)} readable messages ({per_topic}); '
          f'80 + 80 were published')
    again = bag.read_bag(str(fixed))
    assert not again.truncated and again.topics() == readable.topics()
    from rosbags.highlevel import AnyReader
    with AnyReader([fixed]) as reader:
        connections = [c for c in reader.connections if c.topic == '/pegflex/test_chatter']
        texts = [reader.deserialize(data, c.msgtype).data
                 for c, _, data in reader.messages(connections=connections)]
    assert texts == [str(i) for i in range(len(texts))] and texts

    # a recorder started on the killed file's name recovers it first (next to the first copy)
    second = spawn(ros_exe('pegflex_executor', 'recorder'), '--ros-args',
                   '-p', f'output:={path}')
    second.wait_for_output('recorder ready')
    copy = tmp_path / 'killed.recovered-2.mcap'
    assert f'recovered {len(expected)} messages to {copy}' in second.output(), second.output()
    assert sorted(_indexed_messages(copy)[0]) == expected
    assert second.stop(signal.SIGINT) == 0, second.output()
    assert not bag.read_bag(str(path)).truncated


def test_recover_a_file_cut_inside_a_chunk(tmp_path):
    from pegflex_executor.recover import recover_bag
    path = str(tmp_path / 'cut.mcap')
    writer = bag.BagWriter(path, flush_period=3600.0)
    writer.add_topic('/chatter', 'std_msgs/msg/String')
    for i in range(10):
        writer.write('/chatter', serialize_message(String(data=f'a{i}')), 10 + i)
    writer.flush()
    size = len(open(path, 'rb').read())
    for i in range(10):
        writer.write('/chatter', serialize_message(String(data=f'b{i}')), 100 + i)
    writer.flush()
    data = open(path, 'rb').read()
    cut = tmp_path / 'cut2.mcap'
    cut.write_bytes(data[:size + (len(data) - size) // 2])
    result = recover_bag(str(cut), str(tmp_path / 'fixed.mcap'))
    assert result.messages == {'/chatter': 10} and not result.complete
    assert result.cut_record == 'chunk record' and result.readable_end == size
    assert 'inside a chunk record' in result.summary()
    theirs, rosbags = _indexed_messages(tmp_path / 'fixed.mcap')
    assert [deserialize_message(d, String).data for _, _, d in theirs] == \
        [f'a{i}' for i in range(10)]
    assert theirs == rosbags
    assert not (tmp_path / 'fixed.mcap.partial').exists()


def test_recover_skips_a_corrupted_chunk_and_keeps_the_next(tmp_path):
    from mcap.reader import make_reader
    from pegflex_executor.recover import recover_bag
    path = tmp_path / 'three.mcap'
    writer = bag.BagWriter(str(path), flush_period=3600.0)
    writer.add_topic('/chatter', 'std_msgs/msg/String')
    for k, chunk in enumerate('abc'):
        for i in range(10):
            writer.write('/chatter', serialize_message(String(data=f'{chunk}{i}')),
                         10 + 100 * k + i)
        writer.flush()
    writer.close()
    with open(path, 'rb') as f:
        second = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[second.chunk_start_offset + second.chunk_length - 12] ^= 0xFF  # in its zstd data
    path.write_bytes(bytes(data))
    result = recover_bag(str(path), str(tmp_path / 'fixed.mcap'))
    assert result.complete and result.messages == {'/chatter': 20}
    assert '1 corrupted chunk(s) skipped' in result.error
    theirs, rosbags = _indexed_messages(tmp_path / 'fixed.mcap')
    assert [deserialize_message(d, String).data for _, _, d in theirs] == \
        [f'{c}{i}' for c in 'ac' for i in range(10)]
    assert theirs == rosbags


def test_recover_exit_codes(ros_exe, tmp_path):
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'not an mcap file at all')
    run = _run_recover(ros_exe, junk)
    assert run.returncode == 1 and 'nothing readable' in run.stderr, run.stderr
    assert not (tmp_path / 'junk.recovered.mcap').exists()
    assert _run_recover(ros_exe, tmp_path / 'missing.mcap').returncode == 2
    assert _run_recover(ros_exe, junk, '-o', junk).returncode == 2
    assert _run_recover(ros_exe, junk, '--in-place', '-o', 'x.mcap').returncode == 2
    # a complete bag is rewritten as it is; --in-place replaces it
    path = str(tmp_path / 'whole.mcap')
    writer = bag.BagWriter(path)
    writer.add_topic('/chatter', 'std_msgs/msg/String')
    writer.write('/chatter', serialize_message(String(data='x')), 5)
    writer.close()
    run = _run_recover(ros_exe, path, '--in-place')
    assert run.returncode == 0 and 'is complete' in run.stdout, run.stdout + run.stderr
    assert [m.data for m in bag.read_bag(path).messages] == [serialize_message(String(data='x'))]


def test_replay_refuses_topics_the_bag_does_not_have(spawn, ros_exe):
    # a mistyped --topics played nothing and exited 0; now one line names what the bag has
    from conftest import WORKSPACE
    bag = WORKSPACE / 'bags' / 'paper_strips.mcap'
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(bag), '--topics', '/pegflex/scan',
                   '/nope')
    assert replay.popen.wait(60) == 1, replay.output()
    lines = replay.output().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f'replay: {bag} has no messages on /nope; it has ') and '/pegflex/scan' in lines[0], lines


def test_replay_names_the_topics_nobody_subscribed_to(spawn, ros_exe):
    from conftest import WORKSPACE
    bag = WORKSPACE / 'bags' / 'paper_strips.mcap'
    replay = spawn(ros_exe('pegflex_executor', 'replay'), str(bag), '--topics', '/pegflex/scan',
                   '--delay', '0', '--wait-subscribers', '0.5', '--rate', '100')
    assert replay.popen.wait(60) == 0, replay.output()
    assert 'no subscriber after 0.5 s on /pegflex/scan; playing anyway' in replay.output()


def test_recover_leaves_a_complete_bag_and_never_overwrites_a_copy(ros_exe, tmp_path):
    import shutil
    from conftest import WORKSPACE
    whole = tmp_path / 'whole.mcap'
    shutil.copy(WORKSPACE / 'bags' / 'paper_strips.mcap', whole)
    run = _run_recover(ros_exe, whole)
    assert run.returncode == 0 and 'is complete (footer and end magic): nothing to do' in \
        run.stdout, run.stdout + run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ['whole.mcap']
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(whole.read_bytes()[:-100])      # the footer and end magic gone
    first, second = _run_recover(ros_exe, cut), _run_recover(ros_exe, cut)
    assert first.returncode == 0 and second.returncode == 0, first.stderr + second.stderr
    a, b = tmp_path / 'cut.recovered.mcap', tmp_path / 'cut.recovered-2.mcap'
    assert a.read_bytes() == b.read_bytes() and not bag.read_bag(str(b)).truncated


def test_a_file_that_is_not_an_mcap_is_named_by_its_first_bytes(tmp_path):
    text = tmp_path / 'notes.mcap'
    text.write_bytes(b'# just a text file\n')
    with pytest.raises(ValueError, match=r"is not an MCAP file: it starts with b'# just a', not "
                                         r"MCAP's magic"):
        bag.read_bag(str(text))
