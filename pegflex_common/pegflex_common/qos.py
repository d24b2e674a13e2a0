# SPDX-License-Identifier: Apache-2.0
"""
The QoS of the cell's topics and services: one definition, used by every publisher and client.

- ``STREAM_QOS`` (reliable, volatile, keep last 100): the pipeline's data streams
  (/pegflex/scan, /pegflex/deformation, /pegflex/features). Scans are modelled one at a time,
  more slowly than a burst of them arrives (a conveyor that stalled, a replayed bag), so the
  burst waits in this queue; a publisher must keep as many for a burst to survive a slow
  subscriber, and the coordinator keeps as many on these topics.
- ``EVENT_QOS`` (reliable, volatile, keep last 10): every message is an event (/pegflex/plan).
- ``LATCHED_EVENTS`` (reliable, transient local, keep last 100): /pegflex/outcome and
  /pegflex/cell_status, so a monitor or a recorder that joins late (or whose discovery finishes
  late) still gets the recent ones; subscribe with the same profile to receive them (a volatile
  subscriber matches too, and gets what is published after it matched).
- ``LATCHED_SCENE`` (reliable, transient local, keep last 1): the latest picture, for late
  subscribers such as RViz (/pegflex/markers, published by trajectory_node and arm_sim alike,
  /pegflex/path), so one latched subscriber matches every publisher.
- ``SERVICE_QOS`` (reliable, volatile, keep last ``SERVICE_DEPTH`` = 1000): the density's
  services. The default service QoS (keep last 10) drops requests once more than about ten are
  queued, in the client's and in the server's reader, when a client pipelines calls at a busy
  server; with this depth a burst of 200 concurrent calls from one client (or five such clients)
  is queued, not dropped. Both ends need it: clients of /pegflex/get_control_point and
  /pegflex/add_experience that send bursts create their client with ``qos_profile=SERVICE_QOS``.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

STREAM_DEPTH = 100
STREAM_QOS = QoSProfile(depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
EVENT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_EVENTS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_SCENE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
SERVICE_DEPTH = 1000
SERVICE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=SERVICE_DEPTH)
