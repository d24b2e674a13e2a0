# SPDX-License-Identifier: Apache-2.0
"""The test run's private DDS domain (conftest.py): the nodes it spawns hold it too."""

import os

HERE = os.path.dirname(os.path.abspath(__file__))
NODE = os.path.join(HERE, 'signal_node.py')


def test_a_spawned_node_holds_the_domain_lock_of_the_run(spawn):
    # a run killed before its teardown leaves its nodes running in its domain; as long as they
    # hold the lock file open, the next run cannot claim that domain and talk to them
    lock = f'/tmp/pegflex-domain-{os.environ["ROS_DOMAIN_ID"]}.lock'
    node = spawn(NODE)
    node.wait_for_output('signal_node ready', timeout=30)
    fd_dir = f'/proc/{node.popen.pid}/fd'
    held = set()
    for fd in os.listdir(fd_dir):
        try:
            held.add(os.readlink(os.path.join(fd_dir, fd)))
        except FileNotFoundError:   # closed meanwhile by one of the node's threads
            pass
    assert lock in held, f"{lock} not among the node's open files {sorted(held)}"
    assert node.stop() == 0, node.output()
