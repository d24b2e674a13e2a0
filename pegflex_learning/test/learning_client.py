# SPDX-License-Identifier: Apache-2.0
"""
Test peer: a separate client process of density_server (not collected by pytest).

``learning_client.py query N F1,F2,...`` sends N get_control_point calls one after another;
``learning_client.py insert N TAG D`` sends N add_experience calls (object ids TAG-i, dimension
D). Prints ``done <kind> ok=<answered and successful> of <N>`` at the end.
"""

import sys
import time

from pegflex_common.qos import SERVICE_QOS
from pegflex_common.resend import first_answer, spun
from pegflex_msgs.msg import ControlPoint
from pegflex_msgs.srv import AddExperience, GetControlPoint
import rclpy
from rclpy.executors import SingleThreadedExecutor


def main() -> int:
    """Run the client."""
    kind, n = sys.argv[1], int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node(f'learning_client_{kind}_{int(time.time() * 1e6) % 10 ** 6}')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    ok = 0
    try:
        srv = GetControlPoint if kind == 'query' else AddExperience
        name = '/pegflex/get_control_point' if kind == 'query' else '/pegflex/add_experience'
        client = node.create_client(srv, name, qos_profile=SERVICE_QOS)
        if not client.wait_for_service(timeout_sec=20.0):
            print('service not available', flush=True)
            return 1
        # a request without features is refused (nothing changes): sent every second until
        # answered, so the server has matched this client's response reader before the calls
        # counted below, whose replies it would otherwise drop after 100 ms (rmw_fastrtps)
        answered = first_answer(lambda: client.call_async(srv.Request()), spun(executor),
                                20.0, 1.0, drop=client.remove_pending_request)
        if answered is None:
            print('no answer to the probe within 20 s', flush=True)
            return 1
        print(f'{kind} client ready', flush=True)
        for i in range(n):
            if kind == 'query':
                req = GetControlPoint.Request(features=[float(v) for v in sys.argv[3].split(',')])
            else:
                d = int(sys.argv[4])
                req = AddExperience.Request(
                    object_id=f'{sys.argv[3]}-{i}', features=[0.1] * d, success=True,
                    control_point=ControlPoint(x=0.5, z=0.5, pitch=0.5),
                    min_clearance=0.001, source='sim')
            future = client.call_async(req)
            executor.spin_until_future_complete(future, timeout_sec=20.0)
            res = future.result() if future.done() else None
            ok += bool(res is not None and (res.success if kind == 'query' else res.accepted))
        print(f'done {kind} ok={ok} of {n}', flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
