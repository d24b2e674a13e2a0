# SPDX-License-Identifier: Apache-2.0
"""run_node's stop on SIGINT and SIGTERM, as a process: exit 0, the context up for on_stop."""

import os
import signal

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
NODE = os.path.join(HERE, 'signal_node.py')


@pytest.mark.parametrize('executor', ['single', 'cell'])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_node_in_order_with_the_context_up(spawn, executor, sig):
    # rclpy's own handler shut the context down from its thread: on_stop then found it down
    # (its publish failed, on SIGINT as on SIGTERM), and a wait set made meanwhile failed
    # (the recorder's exit 1 in CI)
    args = [NODE] + (['cell'] if executor == 'cell' else [])
    node = spawn(*args)
    node.wait_for_output('signal_node ready', timeout=30)
    assert node.stop(sig, timeout=15) == 0, node.output()
    out = node.output()
    assert 'on_stop: context ok True' in out and 'on_stop: published' in out, out
    assert 'Traceback' not in out, out


def test_an_idle_node_stops_on_a_signal(spawn):
    # nothing wakes its wait but the signal (the watcher of the wakeup fd)
    node = spawn(NODE)
    node.wait_for_output('signal_node ready', timeout=30)
    assert node.stop(signal.SIGINT, timeout=10) == 0, node.output()
    assert 'on_stop: context ok True' in node.output()


def test_a_busy_node_stops_cleanly_on_every_signal(spawn):
    # a 0.2 ms timer remakes the wait set all the time: with rclpy's handler 10 of 80 such
    # stops failed (RCLError 'failed to initialize wait set'); each must exit 0 here
    for i in range(12):
        node = spawn(NODE, 'busy')
        node.wait_for_output('signal_node ready', timeout=30)
        sig = signal.SIGINT if i % 2 == 0 else signal.SIGTERM
        assert node.stop(sig, timeout=15) == 0, node.output()
        assert 'Traceback' not in node.output(), node.output()
