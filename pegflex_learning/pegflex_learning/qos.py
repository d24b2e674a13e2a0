# SPDX-License-Identifier: Apache-2.0
"""
The QoS of the density services, chosen for bursts.

The default service QoS (reliable, keep last 10) drops requests once more than about ten are
queued, in the client's and in the server's reader, when a client pipelines calls at a busy
server. ``SERVICE_QOS`` is reliable, volatile, keep last ``SERVICE_DEPTH`` (1000): a burst of
200 concurrent calls from one client (or five such clients) is queued, not dropped. Both ends
need it: clients of /pegflex/get_control_point and /pegflex/add_experience that send bursts
create their client with ``qos_profile=SERVICE_QOS``.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

SERVICE_DEPTH = 1000
SERVICE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=SERVICE_DEPTH)
