# SPDX-License-Identifier: Apache-2.0
"""Bare std_srvs/Trigger server on /pegflex_bench/trigger: a plain single-threaded rclpy node."""

import rclpy
from rclpy.executors import ExternalShutdownException
from std_srvs.srv import Trigger


def main() -> None:
    """Serve Trigger until interrupted."""
    rclpy.init()
    node = rclpy.create_node('pegflex_bench_trigger')

    def on_trigger(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = True
        return response

    node.create_service(Trigger, '/pegflex_bench/trigger', on_trigger)
    node.get_logger().info('trigger server ready')
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
