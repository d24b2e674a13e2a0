# SPDX-License-Identifier: Apache-2.0
"""
The QoS of the cell's topics and services: one definition, used by every publisher and client.

- ``STREAM_QOS`` (reliable, volatile, keep last 100): /pegflex/scan. Scans are modelled one at
  a time, more slowly than a burst of them arrives (a conveyor that stalled, a replayed bag),
  so the burst waits in this queue; a publisher must keep as many for a burst to survive a slow
  subscriber, and the coordinator keeps as many. Volatile, so that any scanner driver (a
  default-QoS publisher) feeds the cell; the scanner holds its scans until the nodes the
  cell needs have subscribed (its ``wait_for_nodes``), so none is published into the void.
- ``PIPELINE_QOS`` (reliable, transient local, keep last 100): /pegflex/deformation and
  /pegflex/features, which only the cell's own nodes publish. Latched, so a subscriber whose
  discovery finishes after the first model was published (the coordinator, feature_node, the
  recorder, at a cold start) still gets the last 100: a model is never lost to a start-up
  race, and the coordinator never falls back to the services for it. Subscribe with this
  profile to get them (a volatile subscriber matches too, and gets only later ones).
- ``EVENT_QOS`` (reliable, volatile, keep last 10): every message is an event
  (/pegflex/trajectory).
- ``LATCHED_EVENTS`` (reliable, transient local, keep last ``LATCHED_EVENTS_DEPTH`` = 100):
  /pegflex/outcome and /pegflex/cell_status, so a monitor or a recorder that joins late (or
  whose discovery finishes late) still gets the last 100 of each; subscribe with the same
  profile to receive them (a volatile subscriber matches too, and gets only what is published
  after it matched). 100 outcomes are a long shift of the cell (one insertion takes seconds)
  and a few hundred kilobytes of history kept by the coordinator; every publisher and
  subscriber of the two topics (coordinator, recorder, replay, tests, tools) uses this profile.
- ``LATCHED_SCENE`` (reliable, transient local, keep last 1): the latest picture, for late
  subscribers such as RViz (/pegflex/markers, published by trajectory_node and arm_sim alike,
  /pegflex/path), so one latched subscriber matches every publisher.
- ``SERVICE_QOS`` (reliable, volatile, keep last ``SERVICE_DEPTH`` = 1000): the density's
  services. The default service QoS (keep last 10) drops requests once more than about ten are
  queued, in the client's and in the server's reader, when a client pipelines calls at a busy
  server; with this depth a burst of 200 concurrent calls from one client (or five such clients)
  is queued, not dropped. Both ends need it: clients of /pegflex/get_control_point and
  /pegflex/add_experience that send bursts create their client with ``qos_profile=SERVICE_QOS``.

``TOPIC_QOS`` / :func:`topic_qos` map each of these topics to its profile, for the tools that
handle any topic by name (recorder, replay).
"""

from typing import Dict, Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

STREAM_DEPTH = 100
STREAM_QOS = QoSProfile(depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
PIPELINE_QOS = QoSProfile(depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
EVENT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_EVENTS_DEPTH = 100
LATCHED_EVENTS = QoSProfile(depth=LATCHED_EVENTS_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_SCENE = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
SERVICE_DEPTH = 1000
SERVICE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=SERVICE_DEPTH)

#: The profile of each of the cell's topics that this module fixes, for the tools that handle
#: any topic (the recorder subscribes, replay publishes, with the topic's own profile).
TOPIC_QOS: Dict[str, QoSProfile] = {
    '/pegflex/scan': STREAM_QOS,
    '/pegflex/deformation': PIPELINE_QOS,
    '/pegflex/features': PIPELINE_QOS,
    '/pegflex/trajectory': EVENT_QOS,
    '/pegflex/outcome': LATCHED_EVENTS,
    '/pegflex/cell_status': LATCHED_EVENTS,
    '/pegflex/markers': LATCHED_SCENE,
    '/pegflex/trajectory_path': LATCHED_SCENE,
}


def topic_qos(topic: str) -> Optional[QoSProfile]:
    """Return the cell's profile of ``topic`` (a copy), or None for a topic not in TOPIC_QOS."""
    profile = TOPIC_QOS.get(topic)
    return None if profile is None else QoSProfile(
        history=profile.history, depth=profile.depth, reliability=profile.reliability,
        durability=profile.durability)
