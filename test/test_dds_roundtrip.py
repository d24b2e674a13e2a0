# SPDX-License-Identifier: Apache-2.0
"""A real round trip over DDS between two processes with pegflex_msgs types."""

import os
from pathlib import Path
import threading

from pegflex_msgs.msg import InsertionOutcome
from pegflex_msgs.srv import GetControlPoint
import pytest

pytestmark = pytest.mark.dds


def test_private_domain_is_set():
    assert 0 < int(os.environ['ROS_DOMAIN_ID']) <= 101
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_service_and_topic_between_processes(spawn, ros_client):
    server = spawn(Path(__file__).with_name('echo_server.py'))
    server.wait_for_output('echo server ready')
    received = []
    got = threading.Event()

    def on_outcome(msg: InsertionOutcome) -> None:
        received.append(msg)
        got.set()

    ros_client.node.create_subscription(InsertionOutcome, '/pegflex_test/outcome',
                                        on_outcome, 10)
    client = ros_client.node.create_client(GetControlPoint, '/pegflex_test/get_control_point')
    # The subscription must be matched before the publish, or the first message is lost.
    features = [0.25, -1.5, 3.0]
    for _ in range(50):
        response = ros_client.call(client, GetControlPoint.Request(features=features))
        if got.wait(0.2):
            break
    assert response.success
    assert response.message == '3 features'
    assert (response.control_point.x, response.control_point.z) == (-1.5, 3.0)
    assert response.control_point.pitch == pytest.approx(1.75)
    assert response.particles == 3
    assert received, 'no InsertionOutcome arrived on /pegflex_test/outcome'
    assert list(received[-1].features) == features
    assert received[-1].object_id == 'echo-3'
    assert received[-1].control_point.z == 3.0
