# SPDX-License-Identifier: Apache-2.0
"""
Test peer for test_dds_roundtrip.py: a second process on the DDS graph.

Serves /pegflex_test/get_control_point (pegflex_msgs/srv/GetControlPoint) answering with
values derived from the request, and publishes an InsertionOutcome on /pegflex_test/outcome
for every request, carrying the request's features back.
"""

from pegflex_msgs.msg import ControlPoint, InsertionOutcome
from pegflex_msgs.srv import GetControlPoint
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


class EchoServer(Node):

    def __init__(self) -> None:
        super().__init__('pegflex_echo_server')
        self._pub = self.create_publisher(InsertionOutcome, '/pegflex_test/outcome', 10)
        self._srv = self.create_service(GetControlPoint, '/pegflex_test/get_control_point',
                                        self._on_request)
        self.get_logger().info('echo server ready')

    def _on_request(self, request: GetControlPoint.Request,
                    response: GetControlPoint.Response) -> GetControlPoint.Response:
        f = list(request.features)
        response.success = bool(f)
        response.message = f'{len(f)} features'
        response.control_point = ControlPoint(x=min(f, default=0.0), z=max(f, default=0.0),
                                              pitch=float(sum(f)))
        response.particles = len(f)
        self._pub.publish(InsertionOutcome(object_id=f'echo-{len(f)}', success=response.success,
                                           features=f, control_point=response.control_point))
        return response


def main() -> None:
    rclpy.init()
    node = EchoServer()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
