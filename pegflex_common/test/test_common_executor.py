# SPDX-License-Identifier: Apache-2.0
"""CellExecutor in one process over real rclpy: raising callbacks, bounded waiting shutdown."""

import functools
import threading
import time

from conftest import wait_until
from pegflex_common.executor import CellExecutor, construct_node, StartupRefused
import pytest
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from std_msgs.msg import String


_wait_until = functools.partial(wait_until, timeout=10.0, interval=0.01)


def _spin(executor):
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    return thread


def test_a_raising_callback_is_reported_and_the_others_go_on(context):
    reports, ticks = [], []
    node = Node('raiser', context=context)

    def bad() -> None:
        raise RuntimeError('boom')

    node.create_timer(0.01, bad)
    node.create_timer(0.01, lambda: ticks.append(1))
    executor = CellExecutor(2, report=reports.append, context=context)
    executor.add_node(node)
    spinner = _spin(executor)
    try:
        assert _wait_until(lambda: len(reports) >= 3 and len(ticks) >= 3)
        assert 'raiser' in reports[0] and 'RuntimeError: boom' in reports[0]
    finally:
        assert executor.shutdown(timeout_sec=5.0)
        spinner.join(5.0)
        node.destroy_node()
    assert not spinner.is_alive()


def test_shutdown_waits_for_the_callback_in_flight(context):
    started, finished = threading.Event(), []
    node = Node('slow', context=context)
    timer = None

    def slow() -> None:
        timer.cancel()
        started.set()
        time.sleep(0.5)
        finished.append(node.get_name())  # the node is still whole here

    timer = node.create_timer(0.01, slow)
    executor = CellExecutor(2, context=context)
    executor.add_node(node)
    spinner = _spin(executor)
    assert started.wait(10.0)
    assert set(executor.in_flight()) == {'slow Timer'}
    assert executor.shutdown(timeout_sec=10.0)
    assert finished == ['slow']  # shutdown returned after the callback, not before
    assert executor.in_flight() == []
    spinner.join(5.0)
    assert not spinner.is_alive()
    node.destroy_node()


def test_shutdown_is_bounded_and_names_a_stuck_callback(context):
    release, started = threading.Event(), threading.Event()
    node = Node('stuck', context=context)
    group = ReentrantCallbackGroup()

    def stuck_callback() -> None:
        started.set()
        release.wait(30.0)

    timer = node.create_timer(0.01, lambda: (timer.cancel(), stuck_callback()),
                              callback_group=group)
    executor = CellExecutor(2, context=context)
    executor.add_node(node)
    spinner = _spin(executor)
    try:
        assert started.wait(10.0)
        assert not executor.shutdown(timeout_sec=0.2)
        assert set(executor.in_flight()) == {'stuck Timer'}
        assert 'stuck_callback' in executor.stacks()
    finally:
        release.set()
    assert _wait_until(lambda: executor.in_flight() == [])
    spinner.join(5.0)
    node.destroy_node()


def test_shutdown_drops_queued_callbacks_without_waiting_for_them(context):
    started = threading.Event()
    node = Node('busy', context=context)
    group = ReentrantCallbackGroup()

    def slow() -> None:
        started.set()
        time.sleep(0.5)

    node.create_timer(0.01, slow, callback_group=group)
    node.create_timer(0.01, lambda: None, callback_group=group)
    executor = CellExecutor(1, context=context)  # one thread: the others queue behind slow()
    executor.add_node(node)
    spinner = _spin(executor)
    assert started.wait(10.0)
    assert _wait_until(lambda: len(executor.in_flight()) >= 2)  # one running, one queued
    # the queued callbacks are dropped, the running one is waited for: all done in time
    assert executor.shutdown(timeout_sec=5.0)
    assert executor.in_flight() == []
    spinner.join(5.0)
    assert not spinner.is_alive()
    node.destroy_node()


def test_a_task_waiting_for_a_pool_thread_is_submitted_once(context):
    # One pool thread, held by a blocking callback: the next message's task waits in the pool's
    # queue, and rclpy yields it again on every pass of the dispatch loop until it starts.
    release, received = threading.Event(), []
    node = Node('blocked', context=context)
    group = ReentrantCallbackGroup()

    def on_message(msg) -> None:
        received.append(msg.data)
        if msg.data == 'first':
            release.wait(10.0)

    node.create_subscription(String, '/pegflex/test_blocked', on_message, 10,
                             callback_group=group)
    publisher = node.create_publisher(String, '/pegflex/test_blocked', 10)
    executor = CellExecutor(1, context=context)
    executor.add_node(node)
    spinner = _spin(executor)
    try:
        assert _wait_until(lambda: publisher.get_subscription_count() > 0)
        publisher.publish(String(data='first'))
        assert _wait_until(lambda: received == ['first'])
        before = executor.stats()['submitted']
        publisher.publish(String(data='second'))
        assert _wait_until(lambda: executor.stats()['held_back'] > 0)
        time.sleep(0.3)  # many passes of the dispatch loop while the pool thread is held
        queued = executor.stats()['submitted'] - before
        release.set()
        assert _wait_until(lambda: received == ['first', 'second'])
        # the second message's task went to the pool once, not once per pass
        assert queued == 1, executor.stats()
    finally:
        release.set()
        assert executor.shutdown(timeout_sec=5.0)
        spinner.join(5.0)
        node.destroy_node()


def test_spin_once_returns_quietly_once_the_context_is_down(context):
    # rclpy's SIGINT handler shuts the context down from its own thread, so a node's on_stop
    # (arm_sim letting its goal end) can find it down between its check and its spin_once:
    # rclpy then fails building the wait set (RCLError), which must not become the node's exit
    node = Node('late', context=context)
    node.create_timer(0.001, lambda: None)
    executor = CellExecutor(2, context=context)
    executor.add_node(node)
    executor.spin_once(timeout_sec=0.05)
    context.shutdown()
    for _ in range(3):
        executor.spin_once(timeout_sec=0.01)  # raised RCLError before the fix
    assert executor.shutdown(timeout_sec=1.0)
    node.destroy_node()


def test_an_inline_callback_goes_to_the_pool_while_inline_if_says_it_is_not_cheap(context):
    # the density server answers a query in the spinning thread only while its density needs
    # no rebuild, so that thread goes on taking inserts off the wire during a long one
    node = Node('inliner', context=context)
    cheap, threads = [True], []
    timer = node.create_timer(0.01, lambda: threads.append(threading.current_thread().name),
                              callback_group=ReentrantCallbackGroup())
    executor = CellExecutor(2, inline=[timer], inline_if=lambda: cheap[0], context=context)
    executor.add_node(node)
    spinner = _spin(executor)
    try:
        assert _wait_until(lambda: len(threads) >= 3)
        inline = list(threads)
        cheap[0] = False
        toggled = len(threads) + 1      # one step may have been dispatched before the switch
        assert _wait_until(lambda: len(threads) >= toggled + 3)
        pooled = threads[toggled:]
    finally:
        assert executor.shutdown(timeout_sec=5.0)
        spinner.join(5.0)
        node.destroy_node()
    assert set(inline) == {spinner.name}                             # in the spinning thread
    assert all(name.startswith('cell') for name in pooled), pooled  # in the pool


def test_a_node_whose_constructor_raises_is_destroyed_there(context):
    # construct_node destroys a partly built node (its publisher and rcl node) while the
    # context is up, instead of leaving it to the garbage collector at interpreter exit
    destroyed = []

    class Refusing(Node):
        def __init__(self, *, code: int) -> None:
            super().__init__('refusing', context=context)
            self.create_publisher(String, 'refusing_out', 1)
            raise StartupRefused(f'refused ({code})')

        def destroy_node(self) -> None:
            destroyed.append(self.get_name())
            super().destroy_node()

    with pytest.raises(StartupRefused, match=r'refused \(7\)') as refused:
        construct_node(functools.partial(Refusing, code=7))
    assert destroyed == ['refusing'] and refused.value.node == 'refusing'   # its logger's name
    built = construct_node(functools.partial(Node, 'built', context=context))
    assert built.get_name() == 'built' and not destroyed[1:]
    built.destroy_node()


def test_a_half_built_node_whose_own_teardown_fails_is_destroyed_by_rclpys(context):
    # a subclass's destroy_node may read what its constructor never made: rclpy's then runs
    from rclpy.exceptions import InvalidHandle

    made = []

    class HalfBuilt(Node):
        def __init__(self) -> None:
            super().__init__('half_built', context=context)
            made.append(self)
            raise StartupRefused('refused early')

        def destroy_node(self) -> None:
            self._engine.close()        # never made: AttributeError
            super().destroy_node()

    with pytest.raises(StartupRefused) as refused:
        construct_node(HalfBuilt)
    assert refused.value.node == 'half_built'
    with pytest.raises(InvalidHandle):
        made[0].get_name()              # its rcl node is gone
