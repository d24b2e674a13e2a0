# SPDX-License-Identifier: Apache-2.0
"""
coordinator: drive every scanned object through the cell, one at a time.

For each ScannedObject on ``/pegflex/scan``: its DeformationModel and ObjectFeatures, taken from
``/pegflex/deformation`` and ``/pegflex/features`` (deformation_node and feature_node model every
scan as it arrives, so a queued object is usually modelled before its turn; after
``topic_wait`` seconds without them the coordinator asks ``/pegflex/compute_deformation`` (pitch
0, the object held level) and ``/pegflex/extract_features`` itself, and says so: a cell_status
``fallback: ...``, the final status and the log line end ``(fallback: model by service)``, and
the log's ``model_wait`` is the wait, ``model`` the service's time; every stage's figure is
timed from that stage's own start, ``scan_to_plan`` from the scan's arrival) ->
``/pegflex/get_control_point`` ->
``/pegflex/plan_insertion`` -> ``/pegflex/grasp`` -> ``/pegflex/execute_insertion`` (action,
with feedback) -> ``/pegflex/outcome``, with ``/pegflex/cell_status`` at every stage and,
optionally, the outcome sent to ``/pegflex/add_experience`` (online learning).

Objects queue up in arrival order while one is being handled; an object id already queued or
handled is ignored (logged), so none is dropped or handled twice. Every call has a timeout;
a missing service, a failed stage or a rejected goal marks the object failed with the reason
and the cell goes on with the next one; a service not yet discovered is waited for up to
``service_timeout``. The pipeline runs on the coordinator's own worker thread, which blocks on
its calls' futures; the executor's threads answer them (the clients have their own reentrant
callback group), so the executor is never blocked. ``close()`` (or destroying the node) ends
a wait in progress at once and stops the worker.
"""

import math
import queue
import threading
import time
import traceback
from typing import Dict, List, Optional, Set

from pegflex_common.executor import (CellExecutor, run_node, StartupRefused,
                                     validate_start_parameters)
from pegflex_common.qos import LATCHED_EVENTS, PIPELINE_QOS, STREAM_DEPTH, STREAM_QOS
from pegflex_common.resend import first_answer
from pegflex_executor import panda
from pegflex_executor.joint_backend import (BACKENDS, check_joint_names,
                                            DEFAULT_JOINT_TRAJECTORY_TOPIC,
                                            DEFAULT_VERDICT_TOPIC, JointTrajectoryBackend,
                                            valid_topic as _valid_topic)
from pegflex_msgs.action import ExecuteInsertion
from pegflex_msgs.msg import (CellStatus, DeformationModel, InsertionOutcome, ObjectFeatures,
                              ScannedObject)
from pegflex_msgs.srv import (AddExperience, ComputeDeformation, ExtractFeatures,
                              GetControlPoint, GraspObject, PlanInsertion)
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node


STAGE_SERVICES = {
    'model': (ComputeDeformation, '/pegflex/compute_deformation'),
    'features': (ExtractFeatures, '/pegflex/extract_features'),
    'control_point': (GetControlPoint, '/pegflex/get_control_point'),
    'plan': (PlanInsertion, '/pegflex/plan_insertion'),
    'grasp': (GraspObject, '/pegflex/grasp'),
    'learn': (AddExperience, '/pegflex/add_experience'),
}


class StageFailed(Exception):
    """A stage of the pipeline failed; the message says which and why."""


class SerialisedActionClient(ActionClient):
    """
    rclpy's ActionClient, safe when its answers are handled on another executor thread.

    Jazzy's ActionClient sends a goal (result, cancel) request first and registers the
    request's sequence number after; under a multi-threaded executor a fast answer can be
    handled in between, is then dropped as 'unexpected' and the goal never gets an answer
    (the insertion times out). Here sending and registering is one step, and an answer is
    handled only after any send in progress has registered. (rclpy's service Client does this
    with its own lock.)
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._send_lock = threading.Lock()

    def send_goal_async(self, *args, **kwargs):
        with self._send_lock:
            return super().send_goal_async(*args, **kwargs)

    def _get_result_async(self, *args, **kwargs):
        with self._send_lock:
            return super()._get_result_async(*args, **kwargs)

    def _cancel_goal_async(self, *args, **kwargs):
        with self._send_lock:
            return super()._cancel_goal_async(*args, **kwargs)

    async def execute(self, taken_data) -> None:
        with self._send_lock:
            pass  # a request being sent right now is registered before its answer is handled
        await super().execute(taken_data)


#: the sources the experience store accepts (pegflex_learning.store.SOURCES)
EXPERIENCE_SOURCES = ('sim', 'real')
#: [s] a wait whose server left the graph still takes an answer arriving this much later
GONE_GRACE = 1.0


class Coordinator(Node):

    def __init__(self, **kwargs) -> None:
        super().__init__('coordinator', **kwargs)
        positive = FloatingPointRange(from_value=0.001, to_value=3600.0)
        self.declare_parameter('service_timeout', 10.0, ParameterDescriptor(
            description='[s] limit for each service call', floating_point_range=[positive]))
        self.declare_parameter('insert_timeout_margin', 30.0, ParameterDescriptor(
            description='[s] added to the trajectory duration to bound the insertion action',
            floating_point_range=[positive]))
        self.declare_parameter('topic_wait', 2.0, ParameterDescriptor(
            description="[s] wait for an object's /pegflex/deformation and /pegflex/features "
                        'before asking the services', floating_point_range=[positive]))
        self.declare_parameter('resend_after', 2.0, ParameterDescriptor(
            description='[s] a request (or goal) unanswered this long is sent once more, and '
                        'again after each further period, within service_timeout; the first '
                        'answer to any copy counts (a request lost in discovery after a '
                        "server's restart is answered by its copy, a slow server's first "
                        'answer is still taken); add_experience is never sent twice',
            floating_point_range=[positive]))
        self.declare_parameter('online_learning', False, ParameterDescriptor(
            description='send every outcome to /pegflex/add_experience'))
        self.declare_parameter('experience_source', 'sim', ParameterDescriptor(
            description='source recorded with online-learning experiences: sim | real'))
        self.declare_parameter('arm_backend', 'action', ParameterDescriptor(
            description='how the insertion is executed: action (/pegflex/execute_insertion, '
                        'arm_sim) | joint_trajectory (a trajectory_msgs/JointTrajectory on '
                        'joint_trajectory_topic, for a ros2_control joint_trajectory_controller '
                        'or arm_sim, followed on /joint_states)', read_only=True))
        self.declare_parameter('joint_trajectory_topic', DEFAULT_JOINT_TRAJECTORY_TOPIC,
                               ParameterDescriptor(
                                   description="joint_trajectory back end: the controller's "
                                               '~/joint_trajectory topic', read_only=True))
        self.declare_parameter('joint_names', list(panda.JOINT_NAMES), ParameterDescriptor(
            description='joint_trajectory back end: the arm joints in the order panda_joint1 '
                        '.. panda_joint7, as the controller and /joint_states name them',
            read_only=True))
        self.declare_parameter('verdict_topic', DEFAULT_VERDICT_TOPIC, ParameterDescriptor(
            description='joint_trajectory back end: the insertion judge (InsertionOutcome; '
                        "arm_sim publishes one per JointTrajectory); '' = none, success is "
                        'then the motion reaching its end and min_clearance NaN',
            read_only=True))
        self.declare_parameter('goal_tolerance', 0.01, ParameterDescriptor(
            description='[rad] joint_trajectory back end: every joint within this of the last '
                        'point on /joint_states ends the motion',
            floating_point_range=[FloatingPointRange(from_value=1e-5, to_value=1.0)]))
        self.declare_parameter('approach_time', 2.0, ParameterDescriptor(
            description='[s] joint_trajectory back end: time_from_start of P0 (the controller '
                        'moves the arm from where it is to P0 in this time)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=600.0)]))
        self.declare_parameter('geometry_file', '', ParameterDescriptor(
            description="cell geometry YAML ('' = pegflex_common's): the arm base and the "
                        'insertion plane of the joint_trajectory back end', read_only=True))
        validate_start_parameters(self, self._validate_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self._clients_group = ReentrantCallbackGroup()
        self._joint_backend: Optional[JointTrajectoryBackend] = None
        if self._param('arm_backend') == 'joint_trajectory':
            self._joint_backend = self._make_joint_backend()
        self._stage_clients = {
            stage: self.create_client(srv, name, callback_group=self._clients_group)
            for stage, (srv, name) in STAGE_SERVICES.items()}
        self._insert = SerialisedActionClient(self, ExecuteInsertion,
                                              '/pegflex/execute_insertion',
                                              callback_group=self._clients_group)
        self._progress = 0.0    # the running insertion's last feedback (its timeout says it)
        self._status_pub = self.create_publisher(CellStatus, '/pegflex/cell_status',
                                                 LATCHED_EVENTS)
        self._outcome_pub = self.create_publisher(InsertionOutcome, '/pegflex/outcome',
                                                  LATCHED_EVENTS)
        self._queue: 'queue.Queue[Optional[ScannedObject]]' = queue.Queue()
        self._arrived: Dict[str, float] = {}  # perf_counter at each scan's arrival
        self._seen: Set[str] = set()
        self._handled: Set[str] = set()
        # The caches below are filled on executor threads and read by the worker.
        self._cache = threading.Condition()
        self._stop = threading.Event()
        self._pending: Set[threading.Event] = set()  # waits of the worker, woken by close()
        self.outcomes: List[InsertionOutcome] = []
        self._scan_sub = self.create_subscription(ScannedObject, '/pegflex/scan', self._on_scan,
                                                  STREAM_QOS)
        # Outputs of the topic path, by object id, kept until the object is handled.
        self._models: Dict[str, DeformationModel] = {}
        self._features: Dict[str, ObjectFeatures] = {}
        self._model_sub = self.create_subscription(
            DeformationModel, '/pegflex/deformation',
            lambda m: self._keep(self._models, m), PIPELINE_QOS)
        self._features_sub = self.create_subscription(
            ObjectFeatures, '/pegflex/features', lambda m: self._keep(self._features, m),
            PIPELINE_QOS)
        # One object at a time, on a thread of its own that blocks on its calls' futures while
        # the executor's threads answer them. (A coroutine awaiting a future would be resumed
        # by rclpy's executor polling it on every wake-up, which costs the process's other
        # nodes far more than a blocked thread.)
        self._worker = threading.Thread(target=self._work, name='coordinator', daemon=True)
        self._worker.start()
        self.get_logger().info('coordinator ready')

    def _on_scan(self, msg: ScannedObject) -> None:
        with self._cache:
            if msg.object_id in self._seen:
                repeated = True
            else:
                repeated = False
                self._seen.add(msg.object_id)
                self._arrived[msg.object_id] = time.perf_counter()
        if repeated:
            self.get_logger().warning(f'object {msg.object_id!r} already queued or handled; '
                                      'ignoring the repeated scan')
            return
        self._queue.put(msg)
        self._status(msg.object_id, CellStatus.STAGE_SCAN,
                     f'queued ({self._queue.qsize()} waiting)')

    def _keep(self, cache: Dict, msg) -> None:
        # kept even before its scan arrives here (the topics are not ordered with one another:
        # a latched model can come first); at most STREAM_DEPTH of objects never scanned
        with self._cache:
            if msg.object_id in self._handled:
                return
            cache[msg.object_id] = msg
            unseen = [k for k in cache if k not in self._seen]
            for k in unseen[:max(0, len(unseen) - STREAM_DEPTH)]:
                del cache[k]
            self._cache.notify_all()

    def _from_topic(self, cache: Dict, object_id: str, deadline: float):
        """Return the object's message from a topic cache, waited for until ``deadline``."""
        with self._cache:
            self._cache.wait_for(lambda: object_id in cache or self._stop.is_set(),
                                 max(0.0, deadline - time.monotonic()))
            self._check_stop()
            return cache.pop(object_id, None)

    def _check_stop(self) -> None:
        if self._stop.is_set():
            raise StageFailed('the coordinator is shutting down')

    def _status(self, object_id: str, stage: str, message: str = '') -> None:
        status = CellStatus(object_id=object_id, stage=stage, message=message)
        status.header.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(status)

    def _work(self) -> None:
        while True:
            scan = self._queue.get()
            if scan is None or self._stop.is_set():
                return
            try:
                self._handle(scan)
            except Exception:  # noqa: B902 - one object's bug must not stop the cell
                self.get_logger().error(f'{scan.object_id}: the coordinator failed:\n'
                                        + traceback.format_exc())
            if self._queue.empty() and not self._stop.is_set():
                self._status('', CellStatus.STAGE_IDLE, 'queue empty')

    def close(self) -> None:
        """Stop the worker: a wait in progress ends at once, the object in hand is failed."""
        self._stop.set()
        self._queue.put(None)
        with self._cache:
            self._cache.notify_all()
            pending = list(self._pending)
        for event in pending:
            event.set()
        self._worker.join(timeout=5.0)
        if self._worker.is_alive():
            self.get_logger().error('the coordinator worker did not stop within 5 s')

    def destroy_node(self) -> None:
        """Stop the worker, then destroy the node."""
        if self._worker.is_alive():
            self.close()
        super().destroy_node()

    def _call(self, stage: str, request, timeout: Optional[float] = None):
        client = self._stage_clients[stage]
        deadline = time.monotonic() + self._param('service_timeout')
        while not client.service_is_ready() and time.monotonic() < deadline:
            self._check_stop()
            time.sleep(0.02)  # not discovered yet: wait, bounded
        if not client.service_is_ready():
            raise StageFailed(f'{stage}: service {client.srv_name} is not available')
        limit = timeout or self._param('service_timeout')
        response = self._send(lambda: client.call_async(request), limit,
                              resend=stage != 'learn', drop=client.remove_pending_request)
        if response is None:
            if not client.service_is_ready():
                raise StageFailed(f'{stage}: service {client.srv_name} went away (no server) '
                                  f'and did not answer within {limit} s')
            raise StageFailed(f'{stage}: no answer from {client.srv_name} within {limit} s '
                              '(the server is there but slow or stuck)')
        ok = response.accepted if stage == 'learn' else response.success
        if not ok:
            raise StageFailed(f'{stage}: {response.message or "failed"} '
                              f'(error_code {response.error_code})')
        return response

    def _send(self, send, timeout: float, resend: bool = True, drop=None, alive=None):
        """
        Send a request with ``send()`` and wait for the first answer, resending if unanswered.

        A copy goes out every ``resend_after`` seconds while nothing has answered, until
        ``timeout``; every copy stays pending, so whichever answers first counts. (DDS can
        lose a request or its response while a restarted server's endpoints are still being
        matched; an idempotent request sent again is answered.) ``drop(future)`` forgets the
        unanswered copies at the end; ``alive`` is passed to :meth:`_wait`. Returns the
        answer, or None after ``timeout`` (or once ``alive()`` is False).
        """
        def resent(copies: int) -> None:
            self.get_logger().warning(f'no answer after {copies * every:.1f} s: sending the '
                                      'request again')
        every = self._param('resend_after') if resend else timeout
        return first_answer(send, lambda futures, seconds: self._wait(futures, seconds, alive),
                            timeout, every, drop=drop, on_resend=resent,
                            stop=None if alive is None else lambda: not alive())

    def _wait(self, futures, timeout: float, alive=None):
        """
        Block the worker on futures; the first one's result, or None after ``timeout`` s.

        ``alive()``, when given, is asked every 0.5 s; once it is False the wait ends (None)
        after at most :data:`GONE_GRACE` s more: an answer the server sent just before it left
        the graph may still be on its way to the executor (arm_sim's SIGINT sends the goal's
        CANCELED result, then leaves; a fresh-clone run reported "went away" instead of the
        arm's reason, the graph's removal having been seen first).
        """
        futures = futures if isinstance(futures, list) else [futures]
        event = threading.Event()
        with self._cache:
            self._pending.add(event)
        for future in futures:
            future.add_done_callback(lambda _: event.set())  # run by the executor
        deadline = time.monotonic() + timeout

        def answered():
            return next((f for f in futures if f.done() and not f.cancelled()), None)

        try:  # the slices only guard against a done callback the executor never ran
            while answered() is None and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    break
                if alive is not None and not alive():
                    event.wait(min(remaining, GONE_GRACE))
                    break
                event.wait(min(remaining, 0.5))
        finally:
            with self._cache:
                self._pending.discard(event)
        self._check_stop()
        done = answered()
        return done.result() if done is not None else None

    def _param(self, name: str):
        return self.get_parameter(name).value

    @staticmethod
    def _validate_parameters(parameters) -> SetParametersResult:
        """Check start-up values and ``param set`` values by one rule."""
        for p in parameters:
            if p.name == 'experience_source' and p.value not in EXPERIENCE_SOURCES:
                return SetParametersResult(successful=False, reason=(
                    f'experience_source {p.value!r} is not one of '
                    f'{", ".join(EXPERIENCE_SOURCES)}'))
            if p.name == 'arm_backend' and p.value not in BACKENDS:
                return SetParametersResult(successful=False, reason=(
                    f'arm_backend {p.value!r} is not one of {", ".join(BACKENDS)}'))
            if p.name == 'joint_names':
                problem = check_joint_names(p.value)
                if problem:
                    return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _make_joint_backend(self) -> JointTrajectoryBackend:
        from pegflex_common.cell_geometry import load
        path = self._param('geometry_file')
        try:
            geometry = load(path or None)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise StartupRefused(f'invalid start-up parameter: geometry_file {path!r}: {err}') \
                from None
        topic = self._param('joint_trajectory_topic')
        verdict = self._param('verdict_topic')
        for name, value in (('joint_trajectory_topic', topic), ('verdict_topic', verdict)):
            if value and not _valid_topic(value):
                raise StartupRefused(f'invalid start-up parameter: {name} {value!r} is not a '
                                     'valid ROS topic name')
        if not topic:
            raise StartupRefused("invalid start-up parameter: joint_trajectory_topic '' is "
                                 'empty; expected the controller topic, e.g. '
                                 f'{DEFAULT_JOINT_TRAJECTORY_TOPIC}')
        backend = JointTrajectoryBackend(self, topic, self._param('joint_names'), geometry,
                                         verdict, callback_group=self._clients_group)
        self.get_logger().info(f'arm back end: joint_trajectory on {topic}, joints '
                               f"{self._param('joint_names')}, verdicts from "
                               f"{verdict or '(none)'}")
        return backend

    def _handle(self, scan: ScannedObject) -> None:
        oid = scan.object_id
        outcome = InsertionOutcome(object_id=oid, success=False, min_clearance=float('nan'))
        latency: Dict[str, float] = {}
        started = time.perf_counter()
        arrived = self._arrived.pop(oid, started)  # scan_to_plan counts from the arrival
        executed = False  # the arm moved: the outcome is an experience worth learning from

        def stage(name: str, status: str, request):
            self._status(oid, status)
            t0 = time.perf_counter()
            response = self._call(name, request)
            latency[name] = (time.perf_counter() - t0) * 1e3
            return response

        fallbacks: List[str] = []

        def from_topic(name: str, status: str, cache: Dict, topic: str, deadline: float):
            # latency[name]: the wait for the topic; on a fallback, latency[name + '_wait'] is
            # that wait and latency[name] the service's own time (stage())
            self._status(oid, status, f'waiting for {topic}')
            t0 = time.perf_counter()
            msg = self._from_topic(cache, oid, deadline)
            latency[name] = (time.perf_counter() - t0) * 1e3
            if msg is None:
                latency[f'{name}_wait'] = latency.pop(name)
                fallbacks.append(name)
                self._status(oid, status, f'fallback: no {topic} for {oid} within topic_wait '
                             f"{self._param('topic_wait'):g} s, asking {STAGE_SERVICES[name][1]}")
            return msg

        try:
            deadline = time.monotonic() + self._param('topic_wait')
            model = from_topic('model', CellStatus.STAGE_MODEL, self._models,
                               '/pegflex/deformation', deadline)
            if model is None:
                model = stage('model', CellStatus.STAGE_MODEL,
                              ComputeDeformation.Request(object=scan, pitch=0.0)).model
            features = from_topic('features', CellStatus.STAGE_FEATURES, self._features,
                                  '/pegflex/features', deadline)
            if features is not None and features.length <= 0.0:
                features = None
                fallbacks.append('features')
            if features is None:
                features = stage('features', CellStatus.STAGE_FEATURES,
                                 ExtractFeatures.Request(model=model)).features
            outcome.features = list(features.values)
            cp = stage('control_point', CellStatus.STAGE_PLAN,
                       GetControlPoint.Request(features=features.values)).control_point
            outcome.control_point = cp
            trajectory = stage('plan', CellStatus.STAGE_PLAN, PlanInsertion.Request(
                model=model, control_point=cp)).trajectory
            latency['scan_to_plan'] = (time.perf_counter() - arrived) * 1e3
            # the model alone: it carries the real section extents the simulator's chain takes
            stage('grasp', CellStatus.STAGE_GRASP, GraspObject.Request(model=model))
            self._status(oid, CellStatus.STAGE_INSERT)
            t0 = time.perf_counter()
            result = self._execute(trajectory, model)
            if getattr(result, 'error_code', 0) == ExecuteInsertion.Result.CANCELED:
                # stopped before its end (a cancel, the arm's shutdown): nothing was judged,
                # so it is no experience of this cp
                raise StageFailed(f'insert: {result.message} (stopped before its end: no '
                                  'experience)')
            executed = True
            latency['insert'] = (time.perf_counter() - t0) * 1e3
            outcome.success = result.success
            outcome.min_clearance = result.min_clearance
            outcome.failure_reason = '' if result.success else f'insert: {result.message}'
        except StageFailed as err:
            outcome.failure_reason = str(err)
        with self._cache:
            self._handled.add(oid)
            self._models.pop(oid, None)
            self._features.pop(oid, None)
        if self._stop.is_set() and not executed:
            # the coordinator is stopping (SIGINT) before the object was tried to its end: no
            # outcome (a monitor would count it as a failed insertion), no experience
            self.get_logger().info(f'{oid}: not finished, the coordinator is stopping '
                                   f'({outcome.failure_reason}): no outcome published')
            return
        outcome.header.stamp = self.get_clock().now().to_msg()
        self._outcome_pub.publish(outcome)
        self.outcomes.append(outcome)
        detail = outcome.failure_reason or \
            f'inserted, min clearance {outcome.min_clearance * 1e3:.2f} mm'
        if fallbacks:
            detail += f' (fallback: {", ".join(fallbacks)} by service)'
        self._status(oid, CellStatus.STAGE_DONE if outcome.success else CellStatus.STAGE_FAILED,
                     detail)
        stages = ' '.join(f'{k}={v:.1f}ms' for k, v in latency.items())
        if fallbacks:
            stages += f' (fallback: {", ".join(fallbacks)} by service)'
        self.get_logger().info(f'{oid}: {"success" if outcome.success else "FAILED"} '
                               f'{outcome.failure_reason} | {stages}')
        if self._param('online_learning') and executed:
            self._learn(outcome)

    def _execute(self, trajectory, model):
        if self._joint_backend is not None:
            try:
                return self._joint_backend.execute(
                    trajectory, model.object_id, approach_time=self._param('approach_time'),
                    goal_tolerance=self._param('goal_tolerance'),
                    wait_timeout=self._param('service_timeout'),
                    margin=self._param('insert_timeout_margin'), stopped=self._stop.is_set)
            except RuntimeError as err:
                self._check_stop()
                raise StageFailed(f'insert: {err}') from None
        if not self._insert.server_is_ready():
            raise StageFailed('insert: action /pegflex/execute_insertion is not available')
        goal = ExecuteInsertion.Goal(trajectory=trajectory, model=model)
        self._progress = 0.0    # the goal's last feedback (one object at a time)
        # A goal is not sent twice: a lost answer to an accepted goal would leave a second
        # copy rejected as 'busy' or, worse, run the insertion twice.
        handle = self._send(lambda: self._insert.send_goal_async(
            goal, feedback_callback=self._on_feedback), self._param('service_timeout'),
            resend=False, alive=self._insert.server_is_ready)
        if handle is None:
            if not self._insert.server_is_ready():
                raise StageFailed('insert: no action server /pegflex/execute_insertion any '
                                  'more (it went away before answering the goal)')
            raise StageFailed('insert: no answer to the goal within the service timeout')
        if not handle.accepted:
            raise StageFailed('insert: goal rejected by /pegflex/execute_insertion')
        last = trajectory.time_from_start[-1] if trajectory.time_from_start else None
        duration = (last.sec + last.nanosec * 1e-9) if last else 0.0
        # The wait ends early when the server leaves the graph (a killed arm_sim is dropped by
        # DDS once its participant's lease expires, Fast DDS: 20 s).
        margin = self._param('insert_timeout_margin')
        wrapped = self._wait(handle.get_result_async(), duration + margin,
                             alive=self._insert.server_is_ready)
        if wrapped is None:
            if not self._insert.server_is_ready():
                raise StageFailed('insert: no action server /pegflex/execute_insertion any '
                                  'more (it went away during the insertion)')
            self._wait(handle.cancel_goal_async(), self._param('service_timeout'))
            raise StageFailed(f'insert: the insertion did not finish within '
                              f'{duration + margin:.1f} s (the {duration:.2f} s trajectory + '
                              f'insert_timeout_margin {margin:g} s; {self._progress:.0%} done '
                              'by its last feedback): canceled')
        return wrapped.result

    def _on_feedback(self, feedback) -> None:
        fb = feedback.feedback
        self._progress = float(fb.progress)
        self.get_logger().debug(f'insert progress {fb.progress:.2f}, '
                                f'clearance {fb.clearance * 1e3:.2f} mm')

    def _learn(self, outcome: InsertionOutcome) -> None:
        if outcome.success and not math.isfinite(outcome.min_clearance):
            self.get_logger().warning(f'{outcome.object_id}: experience not stored: the '
                                      'clearance was not measured (no insertion judge)')
            return
        request = AddExperience.Request(
            object_id=outcome.object_id, features=outcome.features,
            control_point=outcome.control_point, success=outcome.success,
            min_clearance=max(outcome.min_clearance, 0.0) if outcome.success else 0.0,
            source=self._param('experience_source'))
        try:
            response = self._call('learn', request)
            self.get_logger().info(f'{outcome.object_id}: experience stored '
                                   f'({response.particles} particles)')
        except StageFailed as err:
            self.get_logger().error(f'{outcome.object_id}: experience not stored: {err}')


def main(args=None) -> int:
    """Run the coordinator under a CellExecutor (its worker blocks on calls the pool answers)."""
    # on a stop the worker stops first (its waits end at once, the object in hand gets no
    # outcome), while the executor still runs; then the executor shuts down
    return run_node(Coordinator,
                    lambda node: CellExecutor(num_threads=4, report=node.get_logger().error),
                    args=args, shutdown_timeout=5.0, on_stop=lambda node, _: node.close())


if __name__ == '__main__':
    main()
