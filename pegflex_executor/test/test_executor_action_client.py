# SPDX-License-Identifier: Apache-2.0
"""
SerialisedActionClient over real rclpy: every fast answer reaches its goal.

rclpy's own ActionClient drops a goal answer now and then here (logged as 'unexpected goal
response'): the answer is handled on another thread before the request is registered. Busy
threads and a tiny GIL switch interval make that window likely.
"""

from contextlib import contextmanager
import sys
import threading
import time

from pegflex_common.executor import CellExecutor
from pegflex_executor.coordinator_node import SerialisedActionClient
from pegflex_msgs.action import ExecuteInsertion
from rclpy.action import ActionServer
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node

GOALS = 100


@contextmanager
def gil_contention():
    """Switch threads as often as possible, with two threads always wanting the GIL."""
    interval, stop = sys.getswitchinterval(), threading.Event()

    def burn() -> None:
        while not stop.is_set():
            sum(range(100))

    burners = [threading.Thread(target=burn, daemon=True) for _ in range(2)]
    sys.setswitchinterval(1e-6)
    for thread in burners:
        thread.start()
    try:
        yield
    finally:
        stop.set()
        for thread in burners:
            thread.join()
        sys.setswitchinterval(interval)


def _wait(future, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.0005)
    return future.done()


def run_goals(context, client_class) -> int:
    """Send GOALS goals one after the other; return how many got a goal answer and a result."""
    server_node = Node('fast_arm', context=context)
    client_node = Node('fast_coordinator', context=context)

    def execute(handle):
        handle.succeed()
        return ExecuteInsertion.Result(success=True)

    server = ActionServer(server_node, ExecuteInsertion, '/test/fast_insertion', execute,
                          callback_group=ReentrantCallbackGroup())
    client = client_class(client_node, ExecuteInsertion, '/test/fast_insertion',
                          callback_group=ReentrantCallbackGroup())
    executor = CellExecutor(8, context=context)
    executor.add_node(server_node)
    executor.add_node(client_node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    answered = 0
    try:
        assert client.wait_for_server(timeout_sec=10.0)
        for _ in range(GOALS):
            sent = client.send_goal_async(ExecuteInsertion.Goal())
            if not _wait(sent, 2.0) or not sent.result().accepted:
                continue
            result = sent.result().get_result_async()
            if _wait(result, 2.0) and result.result().result.success:
                answered += 1
    finally:
        executor.shutdown(timeout_sec=5.0)
        spinner.join(5.0)
        server.destroy()
        client.destroy()
        server_node.destroy_node()
        client_node.destroy_node()
    return answered


def test_every_goal_and_result_is_answered_under_a_multithreaded_executor(context):
    with gil_contention():
        assert run_goals(context, SerialisedActionClient) == GOALS
