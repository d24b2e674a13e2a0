# SPDX-License-Identifier: Apache-2.0
"""The whole cell over real DDS: separate processes, the one-process `cell`, failure paths."""

import functools
import math
import os
import re
import signal
import threading
import time

from conftest import subscribed, wait_until
from pegflex_bringup.cell_node import COMPONENTS, share_file
from pegflex_common.qos import LATCHED_EVENTS
from pegflex_learning.shipped import dataset_path
from pegflex_learning.store import ExperienceStore
from pegflex_msgs.action import ExecuteInsertion
from pegflex_msgs.msg import CellStatus, InsertionOutcome, ScannedObject
from pegflex_msgs.srv import GraspObject
from pegflex_sim.conversions import scanned_object_msg
from pegflex_sim.objects import resolve
import pytest
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.time import Time

pytestmark = pytest.mark.dds
DATASET = dataset_path()


def scan_msg(name: str, object_id: str) -> ScannedObject:
    item = resolve(name)
    return scanned_object_msg(object_id, item.vertices, item.faces, item.material,
                              item.grasp_depth, Time().to_msg(), 'scanner')


STRIPS = ['strip_40', 'strip_60', 'strip_80']


_wait_until = functools.partial(wait_until, timeout=90.0)


def _store(tmp_path) -> str:
    path = str(tmp_path / 'experiences.sqlite')
    with ExperienceStore(path) as store:
        store.import_(DATASET)
    return path


def _listen(ros_client):
    # latched as the coordinator publishes them: what was said before discovery finished
    # is delivered too
    outcomes, statuses = [], []
    ros_client.node.create_subscription(InsertionOutcome, '/pegflex/outcome', outcomes.append,
                                        LATCHED_EVENTS)
    ros_client.node.create_subscription(CellStatus, '/pegflex/cell_status', statuses.append,
                                        LATCHED_EVENTS)
    return outcomes, statuses


def _planning(tmp_path):
    """Return the nodes from the scan to the plan: model, features, density, trajectory."""
    return [('pegflex_model', 'deformation_node'), ('pegflex_model', 'feature_node'),
            ('pegflex_learning', 'density_server', '-p', f'store_path:={_store(tmp_path)}'),
            ('pegflex_executor', 'trajectory_node')]


def _start(spawn, ros_exe, *nodes):
    procs = []
    for package, executable, *args in nodes:
        argv = [ros_exe(package, executable)] + (['--ros-args'] + list(args) if args else [])
        procs.append(spawn(*argv))
    for proc in procs:
        proc.wait_for_output('ready', timeout=60)
    return procs


def _check_inserted(outcomes, statuses, ids):
    assert sorted(o.object_id for o in outcomes) == sorted(ids)
    # The final status is published after the outcome, on another topic: DDS orders messages
    # per topic only, so wait (bounded) for each object's last status before reading them.

    def finished(object_id):
        return any(s.object_id == object_id and s.stage in ('done', 'failed') for s in statuses)

    assert _wait_until(lambda: all(finished(i) for i in ids), timeout=30.0), \
        [(s.object_id, s.stage) for s in statuses]
    for outcome in outcomes:
        assert outcome.success, outcome.failure_reason
        assert outcome.failure_reason == ''
        assert 0.0 < outcome.min_clearance < 0.01
        assert len(outcome.features) == 15
        cp = outcome.control_point
        assert all(-0.5 <= v <= 1.5 for v in (cp.x, cp.z, cp.pitch))
        stages = [s.stage for s in statuses if s.object_id == outcome.object_id]
        assert stages[0] == 'scan' and stages[-1] == 'done'
        assert stages.index('model') < stages.index('features') < stages.index('plan') \
            < stages.index('grasp') < stages.index('insert')


def test_three_strips_through_the_cell_in_separate_processes(spawn, ros_exe, ros_client,
                                                             tmp_path):
    outcomes, statuses = _listen(ros_client)
    procs = _start(spawn, ros_exe, *_planning(tmp_path),
                   ('pegflex_sim', 'arm_sim', '-p', 'real_time_factor:=0.0'),
                   ('pegflex_executor', 'coordinator'))
    # deformation_node and the coordinator both subscribe: the scanner waits for both matches
    _start(spawn, ros_exe, ('pegflex_sim', 'scanner', '-p', f'objects:={STRIPS}',
                            '-p', 'period:=0.3', '-p', 'min_subscribers:=2'))
    assert _wait_until(lambda: len(outcomes) >= 3), \
        (procs[-1].output(), [(s.object_id, s.stage) for s in statuses])
    _check_inserted(outcomes, statuses, [f'{name}-{i + 1:04d}' for i, name in enumerate(STRIPS)])
    # the coordinator reports every stage's latency per object (logged after the outcome)
    assert _wait_until(lambda: procs[-1].output().count('scan_to_plan=') == 3, timeout=10), \
        procs[-1].output()
    assert procs[-1].output().count('insert=') == 3


def test_a_rejected_goal_fails_the_object_and_the_cell_goes_on(spawn, ros_exe, ros_client,
                                                               tmp_path):
    """A test peer on the graph grasps but rejects every insertion goal."""
    goals = []

    def on_goal(goal):
        goals.append(goal.trajectory.object_id)
        return GoalResponse.REJECT

    def on_grasp(request, response):
        response.success = True
        response.message = 'held'
        return response

    # the node holds it (RosClient.close destroys it, where nothing spins)

    ActionServer(ros_client.node, ExecuteInsertion, '/pegflex/execute_insertion',
                 execute_callback=lambda handle: ExecuteInsertion.Result(),
                 goal_callback=on_goal)
    ros_client.node.create_service(GraspObject, '/pegflex/grasp', on_grasp)
    outcomes, statuses = _listen(ros_client)
    procs = _start(spawn, ros_exe, *_planning(tmp_path), ('pegflex_executor', 'coordinator'))
    scans = ros_client.node.create_publisher(ScannedObject, '/pegflex/scan', 10)
    assert _wait_until(lambda: subscribed(ros_client.node, scans, 'coordinator',
                                          'deformation_node'))
    for name in ('strip_60', 'strip_80'):
        scans.publish(scan_msg(name, name))
    assert _wait_until(lambda: len(outcomes) >= 2), procs[-1].output()
    assert [o.object_id for o in outcomes] == ['strip_60', 'strip_80']
    assert goals == ['strip_60', 'strip_80'], [o.failure_reason for o in outcomes]
    for outcome in outcomes:
        assert not outcome.success
        assert outcome.failure_reason == 'insert: goal rejected by /pegflex/execute_insertion'
        assert math.isnan(outcome.min_clearance)


def test_an_unanswered_grasp_is_sent_again_and_a_vanished_arm_is_named(spawn, ros_exe,
                                                                       ros_client, tmp_path):
    """
    A peer arm answers a grasp's copy and is SIGKILLed mid-insertion.

    The peer (its own process) leaves the first grasp request unanswered, as if it were lost.
    """
    outcomes, statuses = _listen(ros_client)
    peer = spawn(os.path.join(os.path.dirname(__file__), 'arm_peer.py'))
    peer.wait_for_output('peer ready', timeout=60)
    procs = _start(spawn, ros_exe,
                   ('pegflex_model', 'deformation_node'),
                   ('pegflex_model', 'feature_node'),
                   ('pegflex_learning', 'density_server', '-p', f'store_path:={_store(tmp_path)}'),
                   ('pegflex_executor', 'trajectory_node'),
                   ('pegflex_executor', 'coordinator', '-p', 'resend_after:=1.0',
                    '-p', 'service_timeout:=600.0', '-p', 'insert_timeout_margin:=600.0'))
    scans = ros_client.node.create_publisher(ScannedObject, '/pegflex/scan', 10)
    assert _wait_until(lambda: subscribed(ros_client.node, scans, 'coordinator',
                                          'deformation_node'))
    scans.publish(scan_msg('strip_60', 'strip_60'))
    peer.wait_for_output('goal accepted strip_60', timeout=90)
    # the copy was answered and the cell went on
    assert peer.output().count('grasp strip_60') == 2, peer.output()
    assert 'sending the request again' in procs[-1].output()
    # The arm goes away once it has accepted the goal: before or after its answer reached the
    # coordinator (the transport does not say which), so before the goal's answer or during
    # the insertion. Either way it is found when DDS drops the peer (its lease, 20 s), long
    # before the 600 s timeouts, and named as a lost server.
    peer.stop(signal.SIGKILL)
    assert _wait_until(lambda: len(outcomes) >= 1, timeout=120.0), procs[-1].output()
    assert outcomes[0].failure_reason.startswith(
        'insert: no action server /pegflex/execute_insertion any more (it went away'), \
        procs[-1].output()


def test_coordinator_stopped_during_an_insertion_exits_at_once(spawn, ros_exe, ros_client,
                                                               tmp_path):
    """A test peer accepts the goal and never finishes it; SIGINT ends the coordinator's wait."""
    accepted, release = [], threading.Event()

    def on_goal(goal):
        accepted.append(goal.trajectory.object_id)
        return GoalResponse.ACCEPT

    def execute(handle):
        release.wait(60.0)
        handle.abort()
        return ExecuteInsertion.Result(message='released by the test')

    def on_grasp(request, response):
        response.success = True
        return response

    group = ReentrantCallbackGroup()
    # the node holds it (RosClient.close destroys it, where nothing spins)
    ActionServer(ros_client.node, ExecuteInsertion, '/pegflex/execute_insertion',
                 execute_callback=execute, goal_callback=on_goal, callback_group=group)
    ros_client.node.create_service(GraspObject, '/pegflex/grasp', on_grasp, callback_group=group)
    try:
        procs = _start(spawn, ros_exe,
                       ('pegflex_model', 'deformation_node'),
                       ('pegflex_model', 'feature_node'),
                       ('pegflex_learning', 'density_server', '-p',
                        f'store_path:={_store(tmp_path)}'),
                       ('pegflex_executor', 'trajectory_node'),
                       ('pegflex_executor', 'coordinator', '-p',
                        'insert_timeout_margin:=300.0'))
        scans = ros_client.node.create_publisher(ScannedObject, '/pegflex/scan', 10)
        assert _wait_until(lambda: subscribed(ros_client.node, scans, 'coordinator',
                                              'deformation_node'))
        scans.publish(scan_msg('strip_60', 'strip_60'))
        assert _wait_until(lambda: accepted == ['strip_60']), procs[-1].output()
        time.sleep(0.5)  # the coordinator now waits for the result
        code = procs[-1].stop(signal.SIGINT, timeout=30.0)
        # the worker's wait for the result (up to 300 s more) ended with the node
        assert code == 0, procs[-1].output()
        assert 'did not stop' not in procs[-1].output()
    finally:
        release.set()


def test_an_arm_stopped_during_an_insertion_fails_the_object_and_is_no_experience(
        spawn, ros_exe, ros_client, tmp_path):
    """arm_sim's SIGINT ends the goal CANCELED: the coordinator fails the object, learns none."""
    from pegflex_common.qos import SERVICE_QOS
    from pegflex_msgs.srv import GetDensityInfo
    outcomes, statuses = _listen(ros_client)
    procs = _start(spawn, ros_exe, *_planning(tmp_path),
                   ('pegflex_sim', 'arm_sim', '-p', 'real_time_factor:=0.5'),  # a 7 s motion
                   ('pegflex_executor', 'coordinator', '-p', 'online_learning:=true'))
    info = ros_client.node.create_client(GetDensityInfo, '/pegflex/get_density_info',
                                         qos_profile=SERVICE_QOS)
    before = ros_client.call(info, GetDensityInfo.Request()).experiences
    scans = ros_client.node.create_publisher(ScannedObject, '/pegflex/scan', 10)
    assert _wait_until(lambda: subscribed(ros_client.node, scans, 'coordinator',
                                          'deformation_node'))
    scans.publish(scan_msg('strip_80', 'strip_80'))
    assert _wait_until(lambda: any(s.stage == 'insert' for s in statuses)), procs[-1].output()
    time.sleep(0.5)  # the arm is moving
    arm = procs[-2]
    assert arm.stop(signal.SIGINT) == 0, arm.output()
    assert 'arm_sim is shutting down' in arm.output(), arm.output()
    assert _wait_until(lambda: len(outcomes) == 1, timeout=30.0), procs[-1].output()
    outcome = outcomes[0]
    assert not outcome.success
    assert 'arm_sim is shutting down' in outcome.failure_reason
    assert 'no experience' in outcome.failure_reason
    assert 'experience stored' not in procs[-1].output()
    assert ros_client.call(info, GetDensityInfo.Request()).experiences == before


def test_an_insertion_past_its_budget_is_canceled_and_the_reason_names_the_budget(
        spawn, ros_exe, ros_client, tmp_path):
    """An arm slower than the plan (real_time_factor 0.5: twice the trajectory's time)."""
    outcomes, statuses = _listen(ros_client)
    procs = _start(spawn, ros_exe, *_planning(tmp_path),
                   ('pegflex_sim', 'arm_sim', '-p', 'real_time_factor:=0.5'),
                   ('pegflex_executor', 'coordinator', '-p', 'insert_timeout_margin:=0.5'))
    scans = ros_client.node.create_publisher(ScannedObject, '/pegflex/scan', 10)
    assert _wait_until(lambda: subscribed(ros_client.node, scans, 'coordinator',
                                          'deformation_node'))
    scans.publish(scan_msg('strip_80', 'strip_80'))
    assert _wait_until(lambda: len(outcomes) == 1, timeout=60.0), procs[-1].output()
    reason = outcomes[0].failure_reason
    assert not outcomes[0].success
    got = re.search(r'the insertion did not finish within ([0-9.]+) s \(the ([0-9.]+) s '
                    r'trajectory \+ insert_timeout_margin 0.5 s; (\d+)% done by its last '
                    r'feedback\): canceled', reason)
    assert got, reason
    assert float(got[1]) == pytest.approx(float(got[2]) + 0.5, abs=0.06)
    assert 0 < int(got[3]) < 100, reason     # the arm ran at half the plan's speed


def test_one_process_cell_inserts_and_stops_cleanly(spawn, ros_exe, ros_client, tmp_path):
    outcomes, statuses = _listen(ros_client)
    bag = tmp_path / 'cell.mcap'
    cell = spawn(ros_exe('pegflex_bringup', 'cell'), '--ros-args',
                 '-p', "objects:=['strip_80']", '-p', 'record:=true', '-p', f'output:={bag}',
                 '-p', 'period:=3.0',  # the first scan after this test's subscriptions match
                 '-p', f'store_path:={_store(tmp_path)}')
    cell.wait_for_output('cell ready', timeout=60)
    assert f'{len(COMPONENTS) + 1} nodes in one process' in cell.output()
    assert _wait_until(lambda: len(outcomes) >= 1), cell.output()
    _check_inserted(outcomes, statuses, ['strip_80-0001'])
    time.sleep(1.5)  # the cell keeps serving; the recorder flushes
    assert cell.stop(signal.SIGINT) == 0, cell.output()
    assert f'cell stopped: {len(COMPONENTS) + 1} nodes closed' in cell.output()
    from pegflex_executor.bag import read_bag
    recorded = read_bag(str(bag))
    assert not recorded.truncated
    topics = recorded.topics()
    for topic in ('/pegflex/scan', '/pegflex/deformation', '/pegflex/features',
                  '/pegflex/trajectory', '/pegflex/outcome', '/pegflex/cell_status'):
        assert topic in topics, sorted(topics)


def test_one_process_cell_stops_cleanly_in_the_middle_of_an_insertion(
        spawn, ros_exe, ros_client, tmp_path):
    outcomes, statuses = _listen(ros_client)
    bag = tmp_path / 'cell.mcap'
    cell = spawn(ros_exe('pegflex_bringup', 'cell'), '--ros-args',
                 '-p', "objects:=['strip_80']", '-p', 'record:=true', '-p', f'output:={bag}',
                 '-p', 'period:=3.0', '-p', 'real_time_factor:=0.5',  # a 7 s insertion
                 '-p', f'store_path:={_store(tmp_path)}')
    cell.wait_for_output('cell ready', timeout=60)
    assert _wait_until(lambda: any(s.stage == 'insert' for s in statuses)), cell.output()
    time.sleep(0.5)  # the arm is moving: execute_insertion runs on an executor thread
    assert cell.stop(signal.SIGINT) == 0, cell.output()
    assert not outcomes  # stopped before the insertion ended
    assert f'cell stopped: {len(COMPONENTS) + 1} nodes closed' in cell.output(), cell.output()
    assert 'still running' not in cell.output(), cell.output()
    from pegflex_executor.bag import read_bag
    recorded = read_bag(str(bag))
    assert not recorded.truncated
    assert '/pegflex/trajectory' in recorded.topics()


def test_cell_refuses_an_empty_or_missing_store(spawn, ros_exe, tmp_path):
    empty = str(tmp_path / 'empty.sqlite')
    ExperienceStore(empty).close()
    zero = tmp_path / 'zero.sqlite'
    zero.write_bytes(b'')
    for store, reason in ((empty, 'holds no successful experience'),
                          (str(tmp_path / 'nope.sqlite'), 'does not exist'),
                          (str(zero), '0 bytes, not a pegflex store')):
        cell = spawn(ros_exe('pegflex_bringup', 'cell'), '--ros-args',
                     '-p', f'store_path:={store}')
        assert cell.popen.wait(60) == 2, cell.output()
        assert 'cell refused to start' in cell.output() and reason in cell.output()
    assert not os.path.exists(tmp_path / 'nope.sqlite')


def test_launch_file_starts_the_same_nodes_as_the_cell(ros_exe):
    from pegflex_bringup.layout import NODES
    launch = open(share_file('launch', 'cell.launch.py')).read()
    assert 'from pegflex_bringup.layout import NODES' in launch
    assert len(NODES) == len(COMPONENTS)
    for (package, executable), cls in zip(NODES, COMPONENTS):
        assert cls.__module__.startswith(package + '.')
        assert os.access(ros_exe(package, executable), os.X_OK)


@pytest.mark.parametrize('override, refusal', [
    ('weighting:=bogus', "DensityServer: invalid start-up parameter: weighting 'bogus' is not "
                         'one of clearance, equal'),
    ('grid_u:=0', 'FeatureNode: invalid start-up parameter: Invalid parameter value (0)'),
    # the cell's own parameters too (a traceback, exit 1, before)
    ('record:=maybe', "CellConfig: invalid start-up parameter: Trying to set parameter 'record' "
                      "to 'maybe' of type 'STRING', expecting type 'BOOL'"),
    ('shutdown_timeout:=-1.0', 'CellConfig: invalid start-up parameter: Invalid parameter '
                               'value (-1.0)'),
])
def test_cell_refuses_a_bad_start_up_parameter_of_any_node(spawn, ros_exe, override, refusal):
    cell = spawn(ros_exe('pegflex_bringup', 'cell'), '--ros-args', '-p', override)
    assert cell.popen.wait(120) == 2, cell.output()
    fatal = [line for line in cell.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and f'cell refused to start: {refusal}' in fatal[0], fatal
    assert 'Traceback' not in cell.output()


def test_the_scanner_waits_for_the_readers_cell_yaml_names_and_the_recorder():
    import yaml
    from pegflex_bringup.layout import NODES, scan_readers
    config = yaml.safe_load(open(share_file('config', 'cell.yaml')))
    named = config['scanner']['ros__parameters']['wait_for_nodes']
    assert scan_readers(False) == named == ['deformation_node', 'coordinator']
    assert scan_readers(True) == named + ['recorder']
    executables = {executable for _, executable in NODES}
    assert set(named) <= executables     # each is a node the cell starts
