# SPDX-License-Identifier: Apache-2.0
"""
A stand-in arm for coordinator tests, run as its own process (so a test can SIGKILL it).

Serves /pegflex/grasp, leaving the first request unanswered (as if DDS had lost it) and
answering every later one, and /pegflex/execute_insertion, accepting every goal and never
finishing it. Prints 'grasp <object_id>' and 'goal accepted <object_id>' as they happen.
"""

import threading

from pegflex_msgs.action import ExecuteInsertion
from pegflex_msgs.srv import GraspObject
import rclpy
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor


def main() -> None:
    rclpy.init()
    node = rclpy.create_node('arm_peer')
    never = threading.Event()
    grasps = []

    def on_grasp(request, response):
        grasps.append(request.model.object_id)
        print(f'grasp {request.model.object_id}', flush=True)
        if len(grasps) == 1:
            never.wait(300.0)
        response.success = True
        return response

    def on_goal(goal):
        print(f'goal accepted {goal.trajectory.object_id}', flush=True)
        return GoalResponse.ACCEPT

    def execute(handle):
        never.wait(300.0)
        handle.abort()
        return ExecuteInsertion.Result()

    group = ReentrantCallbackGroup()
    node.create_service(GraspObject, '/pegflex/grasp', on_grasp, callback_group=group)
    ActionServer(node, ExecuteInsertion, '/pegflex/execute_insertion', execute_callback=execute,
                 goal_callback=on_goal, callback_group=group)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    print('peer ready', flush=True)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        never.set()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
