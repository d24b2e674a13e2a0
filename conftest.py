# SPDX-License-Identifier: Apache-2.0
"""
Workspace-wide pytest setup: a private DDS domain per run and helpers to run real nodes.

Every test run takes a ROS_DOMAIN_ID no other pegflex test run on this machine holds (an
flock on /tmp/pegflex-domain-<id>.lock) and limits discovery to localhost, so parallel runs
never see each other's nodes. Subprocesses inherit both through the environment, and the
processes a test starts through the ``spawn`` fixture (:class:`Process`: the nodes of the node
tests) hold the lock too (its file descriptor is passed to them): a run killed before its
teardown (SIGKILL, a CI job's timeout) leaves them running, and they keep the domain, so the
next run takes another one instead of answering its tests with them (seen: a killed run's
deformation_node, with other parameters, answered the next run's service calls). Their own
children, and what a test starts otherwise (``ros2 launch``'s nodes, cold_start's), do not hold
it.
"""

import fcntl
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import Callable, Iterator, List, Optional

import pytest

WORKSPACE = Path(__file__).resolve().parent


def _claim_domain() -> int:
    for domain in range(17, 101):
        handle = open(f'/tmp/pegflex-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _claim_domain.handle = handle  # held (and the lock with it) for the whole run
        return domain
    raise RuntimeError('no free ROS_DOMAIN_ID in 17..100 for this test run')


os.environ['ROS_DOMAIN_ID'] = str(_claim_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ['PYTHONUNBUFFERED'] = '1'


def domain_lock():
    """Return the open lock file of this run's domain (held while it or a child has it open)."""
    return _claim_domain.handle


class Process:
    """A child process (a real node or tool) whose output is kept for failure messages."""

    def __init__(self, argv: List[str], log: Path) -> None:
        self.argv = argv
        self.log = log
        self._out = open(log, 'wb')
        self.popen = subprocess.Popen(argv, stdout=self._out, stderr=subprocess.STDOUT,
                                      start_new_session=True, pass_fds=(domain_lock().fileno(),))

    def output(self) -> str:
        """Everything the process printed so far."""
        if not self._out.closed:
            self._out.flush()
        return self.log.read_text(errors='replace')

    def wait_for_output(self, text: str, timeout: float = 30.0) -> None:
        """Wait until ``text`` appears in the output; fail with the output after ``timeout``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return
            if self.popen.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f'{self.argv} did not print {text!r} within {timeout} s '
                             f'(exit {self.popen.poll()}):\n{self.output()}')

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Send ``sig`` and wait; SIGKILL the process group if it does not exit in time."""
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self._diagnose(sig, timeout)
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(5)
        self._out.close()
        return self.popen.returncode

    def _diagnose(self, sig: int, timeout: float) -> None:
        """Append why a process did not stop to its log: its signal masks and native stacks."""
        pid = self.popen.pid
        lines = [f'--- conftest: pid {pid} did not exit within {timeout} s of signal {sig}']
        try:
            with open(f'/proc/{pid}/status') as status:
                lines += [line.rstrip() for line in status if line.startswith('Sig')]
        except OSError as err:
            lines.append(f'/proc/{pid}/status: {err}')
        if shutil.which('gdb'):
            try:
                got = subprocess.run(['gdb', '-p', str(pid), '-batch', '-ex',
                                      'thread apply all bt'], capture_output=True, text=True,
                                     timeout=60)
                lines.append(got.stdout[-20000:])
            except subprocess.TimeoutExpired:
                lines.append('gdb did not finish within 60 s')
        self._out.write(('\n'.join(lines) + '\n').encode())
        self._out.flush()


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., Process]]:
    """Start processes for a test; all are stopped (SIGINT, then SIGKILL) at teardown."""
    started: List[Process] = []

    def _spawn(*argv: str) -> Process:
        argv_list = [str(a) for a in argv]
        if argv_list[0].endswith('.py'):
            argv_list.insert(0, sys.executable)
        proc = Process(argv_list, tmp_path / f'proc{len(started)}.log')
        started.append(proc)
        return proc

    yield _spawn
    for proc in started:
        proc.stop()


def wait_until(predicate: Callable[[], bool], timeout: float = 30.0,
               interval: float = 0.05) -> bool:
    """Poll ``predicate`` every ``interval`` s; return whether it held within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return False


def subscribed(node, publisher, *node_names: str) -> bool:
    """
    Whether every named node subscribes to ``publisher``'s topic and the publisher matched them.

    A publisher's match count alone can be reached by some other subscriber of the topic first;
    a message published before the intended node's reader is matched is lost for it.
    """
    infos = node.get_subscriptions_info_by_topic(publisher.topic_name)
    found = {info.node_name for info in infos}
    return set(node_names) <= found and publisher.get_subscription_count() >= len(infos)


def ros_executable(package: str, executable: str) -> str:
    """Return ``<prefix>/lib/<package>/<executable>`` from the ament index, as ros2 run does."""
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(package)) / 'lib' / package / executable
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'{path} is not an executable (was the workspace built?)')
    return str(path)


@pytest.fixture
def ros_exe() -> Callable[[str, str], str]:
    """Return the ``ros_executable`` lookup, for tests that start installed nodes."""
    return ros_executable


#: Services whose request may go twice: they answer the same and change nothing (queries),
#: or a second copy leaves the state the first made (a grasp of the same model swaps in the
#: same chain, setting a parameter to the same value; the coordinator resends grasps too).
IDEMPOTENT = frozenset({'GetControlPoint', 'GetDensityInfo', 'ComputeDeformation',
                        'ExtractFeatures', 'PlanInsertion', 'GraspObject', 'GetParameters',
                        'SetParameters'})
#: [s] a query unanswered this long is sent again (RosClient.call)
RESEND_AFTER = 2.0


class RosClient:
    """A test-side rclpy node spun by a background executor; calls wait on futures, bounded."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        import threading
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def call(self, client, request, timeout: float = 30.0, resend: Optional[bool] = None):
        """
        Call a service once it is available; fail after ``timeout`` seconds.

        A query (:data:`IDEMPOTENT`) is sent again every :data:`RESEND_AFTER` s while none of
        its copies has answered, as the coordinator does (``resend_after``): right after
        ``wait_for_service`` the server may not have matched this client's response reader
        yet, and rmw_fastrtps drops the reply after 100 ms (``failed to send response
        (timeout): client will not receive response`` in the server's log; a density_server
        query in a fresh-clone run). Any other request goes once: a second copy would act
        twice (an experience stored twice, the next object scanned). ``resend`` overrides:
        True for a request the server refuses (it changes nothing, e.g. the probe of
        :meth:`matched`), False for one that must go once.
        """
        assert client.wait_for_service(timeout_sec=timeout), \
            f'service {client.srv_name} not available after {timeout} s'
        from pegflex_common.resend import first_answer, polled
        if resend is None:
            resend = client.srv_type.__name__ in IDEMPOTENT
        sent = []

        def send():
            sent.append(client.call_async(request))
            return sent[-1]
        answer = first_answer(send, polled, timeout, RESEND_AFTER if resend else None,
                              drop=client.remove_pending_request)
        if answer is None:
            raise AssertionError(f'no answer within {timeout} s ({len(sent)} request(s) sent '
                                 f'to {client.srv_name})')
        return answer

    def matched(self, client, refused_request, timeout: float = 30.0):
        """
        Return the answer to a request the server refuses, sent until answered (see call).

        Once a reply has come back the server has matched this client's response reader, so
        the replies to the requests that go once (add_experience) are not dropped.
        """
        return self.call(client, refused_request, timeout, resend=True)

    @staticmethod
    def wait(future, timeout: float = 30.0):
        """Wait for an rclpy future without spinning (the executor thread spins)."""
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise AssertionError(f'no answer within {timeout} s')
            time.sleep(0.002)
        return future.result()

    def close(self) -> None:
        """
        Shut the executor down, join it, let the graph settle, destroy the node and context.

        The node's action clients and servers are destroyed here too: a test leaves them to
        this (destroying one while the executor spins races its wait set).

        Settle: the node's view of the graph (nodes, topics, services) unchanged for
        :data:`GRAPH_QUIET` s, at most :data:`GRAPH_SETTLE` s. Fast DDS 2.14 (rmw_fastrtps,
        Jazzy) livelocks destroying a participant while a discovery callback about a peer
        that just left is in flight: ``DomainParticipantImpl::set_listener`` busy-waits for the
        callback, holding the mutex the callback needs to finish (eProsima/Fast-DDS#6513
        describes the busy wait). A fresh-clone run hung so for 10 minutes, at 91 % CPU, in
        ``rcl_node_fini`` after test_replay_skips_a_topic_whose_type_is_not_installed, whose
        replay process had exited a moment before (gdb: the main thread in ``set_listener``,
        a ``dds.udp`` thread in ``onReaderDiscovery`` waiting on the mutex). The peers that
        left before the test ended are then removed before the participant is.
        """
        import rclpy
        from rclpy.action import ActionClient, ActionServer
        # the callbacks and tasks in flight end first (at most 10 s): rclpy's (Jazzy)
        # Executor.shutdown waits for neither (it tests `not self._is_shutdown` right after
        # setting it; tasks are not tracked) and destroys its guard condition, so that an
        # action server's goal still ending then, whose result's done callbacks make a task,
        # failed on it (test_coordinator_stopped_during_an_insertion_exits_at_once: "The
        # following exception was never retrieved: 'NoneType' object has no attribute
        # 'trigger'" after the run's summary, traced to ActionServer._execute_goal)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (
                self.executor._work_tracker.wait(0.0)
                and all(task.done() for task, _, _ in list(self.executor._tasks))):
            time.sleep(0.01)
        self.executor.shutdown()
        self._thread.join(10)
        # a test's action clients and servers, destroyed here, where nothing spins: destroyed
        # from the test while the executor spins, one was added to a wait set after its handle
        # was gone ("Failed to add 'rcl_action_client_t' to wait set: action client pointer is
        # invalid", the spin thread's end, in a fresh-clone run; rclpy's destroy does not wait
        # for a wait set being built from the node's waitables), and the node does not destroy
        # them itself
        for waitable in list(self.node.waitables):
            if isinstance(waitable, (ActionClient, ActionServer)):
                waitable.destroy()
        _settle_graph(self.node)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


#: [s] the graph unchanged this long counts as settled (RosClient.close)
GRAPH_QUIET = 0.25
#: [s] longest wait for it
GRAPH_SETTLE = 3.0


def _settle_graph(node) -> None:
    """Wait until ``node``'s view of the graph has not changed for GRAPH_QUIET s (bounded)."""
    def view():
        return (sorted(node.get_node_names_and_namespaces()),
                sorted((n, tuple(t)) for n, t in node.get_topic_names_and_types()),
                sorted((n, tuple(t)) for n, t in node.get_service_names_and_types()))
    deadline = time.monotonic() + GRAPH_SETTLE
    last, since = view(), time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.05)
        now = view()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= GRAPH_QUIET:
            return


@pytest.fixture
def ros_client(request) -> Iterator[RosClient]:
    """Yield a fresh test-side node on the run's private domain, torn down after the test."""
    client = RosClient('pegflex_test_' + re.sub(r'\W', '_', request.node.name)[:40])
    try:
        yield client
    finally:
        client.close()


@pytest.fixture
def context():
    """Yield an rclpy Context of its own, initialised, for tests that spin executors in-process."""
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()
