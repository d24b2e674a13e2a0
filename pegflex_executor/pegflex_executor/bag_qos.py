# SPDX-License-Identifier: Apache-2.0
"""
QoS profiles in rosbag2's YAML: a bag's ``offered_qos_profiles`` and QoS override files.

rosbag2 keeps, per topic, the profiles its publishers offered (the channel metadata key
``offered_qos_profiles``: a YAML list of profiles), and ``ros2 bag play
--qos-profile-overrides-path FILE`` takes a YAML mapping ``topic: profile``. A profile is a
mapping of the policies' short keys (``ros2 topic info -v`` names them): ``history``
(keep_last | keep_all | system_default), ``depth``, ``reliability`` (reliable | best_effort),
``durability`` (volatile | transient_local), ``liveliness`` (automatic | manual_by_topic),
``deadline``, ``lifespan``, ``liveliness_lease_duration`` (``{sec: S, nsec: N}``) and
``avoid_ros_namespace_conventions``. Older bags (Humble) write the policies as the rmw enum
integers; both are read. A missing policy keeps its default.
"""

from typing import Any, Dict, List, Mapping, Optional

from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

_ENUMS = {'history': HistoryPolicy, 'reliability': ReliabilityPolicy,
          'durability': DurabilityPolicy, 'liveliness': LivelinessPolicy}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
#: sec at or above this is rmw's "infinite" (Humble writes 2147483647, Jazzy 9223372036)
_INFINITE_SEC = 2147483647
#: what playback uses when neither an override nor the bag nor the cell fixes a topic's QoS
DEFAULT_DEPTH = 100


def profile_to_dict(qos: QoSProfile) -> Dict[str, Any]:
    """Return a profile as rosbag2 writes it (short keys, durations as sec/nsec)."""
    out: Dict[str, Any] = {name: getattr(qos, name).short_key for name in _ENUMS}
    out['depth'] = int(qos.depth)
    for name in _DURATIONS:
        ns = int(getattr(qos, name).nanoseconds)
        out[name] = {'sec': ns // 10 ** 9, 'nsec': ns % 10 ** 9}
    out['avoid_ros_namespace_conventions'] = bool(qos.avoid_ros_namespace_conventions)
    return out


def offered_qos_yaml(profiles: List[QoSProfile]) -> str:
    """Return the ``offered_qos_profiles`` metadata text of a topic's publishers' profiles."""
    import yaml
    return yaml.safe_dump([profile_to_dict(p) for p in profiles], sort_keys=False) \
        if profiles else ''


def profile_from_dict(policies: Mapping[str, Any], where: str) -> QoSProfile:
    """
    Return the profile a rosbag2 QoS mapping describes (defaults: reliable, keep last 100).

    :raises ValueError: naming ``where``, the policy and the values allowed.
    """
    if not isinstance(policies, Mapping):
        raise ValueError(f'{where}: expected a mapping of QoS policies, got {policies!r}')
    qos = QoSProfile(depth=DEFAULT_DEPTH)
    for name, value in policies.items():
        if name in _ENUMS:
            enum = _ENUMS[name]
            try:
                setattr(qos, name, enum(value) if isinstance(value, int) and
                        not isinstance(value, bool) else enum.get_from_short_key(str(value)))
            except (KeyError, ValueError):
                allowed = ', '.join(e.short_key for e in enum)
                raise ValueError(f'{where}: {name} {value!r} is not one of {allowed}') from None
        elif name == 'depth':
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f'{where}: depth must be an integer >= 0, got {value!r}')
            qos.depth = value
        elif name in _DURATIONS:
            if not isinstance(value, Mapping) or not {'sec', 'nsec'} <= set(value):
                raise ValueError(f'{where}: {name} must be {{sec: S, nsec: N}}, got {value!r}')
            sec, nsec = int(value['sec']), int(value['nsec'])
            if sec < _INFINITE_SEC and (sec or nsec):
                setattr(qos, name, Duration(nanoseconds=sec * 10 ** 9 + nsec))
        elif name == 'avoid_ros_namespace_conventions':
            qos.avoid_ros_namespace_conventions = bool(value)
        else:
            raise ValueError(f'{where}: unknown QoS policy {name!r} (expected '
                             f'{", ".join([*_ENUMS, "depth", *_DURATIONS])}, '
                             'avoid_ros_namespace_conventions)')
    return qos


def offered_profiles(qos_yaml: str, where: str) -> List[QoSProfile]:
    """Return the profiles of a bag's ``offered_qos_profiles`` text ([] when it has none)."""
    import yaml
    if not qos_yaml or not qos_yaml.strip():
        return []
    try:
        profiles = yaml.safe_load(qos_yaml)
    except yaml.YAMLError as err:
        raise ValueError(f'{where}: offered_qos_profiles is not YAML: {err}') from None
    if not isinstance(profiles, list):
        raise ValueError(f'{where}: offered_qos_profiles is not a list of profiles')
    return [profile_from_dict(p, f'{where} offered profile {i}') for i, p in enumerate(profiles)]


def read_overrides(path: str) -> Dict[str, QoSProfile]:
    """
    Read a ``--qos-profile-overrides-path`` file: ``{topic: profile}``.

    :raises ValueError: an unreadable file, not a mapping, or a bad policy (named).
    """
    import yaml
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except OSError as err:
        raise ValueError(f'QoS overrides {path}: {err.strerror}') from None
    except yaml.YAMLError as err:
        raise ValueError(f'QoS overrides {path} is not YAML: {err}') from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f'QoS overrides {path}: expected a mapping topic -> policies '
                         '(rosbag2 --qos-profile-overrides-path format)')
    overrides = {}
    for topic, policies in data.items():
        where = f'QoS overrides {path}: {topic}'
        qos = profile_from_dict(policies, where)
        for name in _ENUMS:
            if getattr(qos, name).short_key == 'unknown':
                raise ValueError(f'{where}: {name} unknown cannot be offered')
        overrides[str(topic)] = qos
    return overrides


def playback_qos(topic: str, qos_yaml: str, overrides: Mapping[str, QoSProfile],
                 cell: Optional[QoSProfile] = None) -> QoSProfile:
    """
    Return the QoS to publish a recorded topic with.

    The override file's profile, whole, when it names the topic. Else the cell's own profile
    of the topic (``cell``, pegflex_common.qos) or reliable, volatile, keep last 100, with the
    reliability and durability the bag recorded as offered (``offered_qos_profiles``; the first
    profile: latched topics replay latched). Only those two are taken from the record, as
    rosbag2 does: the history and depth a publisher offers are not on the wire (the graph
    reports them unknown, 0).
    """
    if topic in overrides:
        return overrides[topic]
    base = cell if cell is not None else QoSProfile(depth=DEFAULT_DEPTH)
    qos = QoSProfile(history=base.history, depth=base.depth, reliability=base.reliability,
                     durability=base.durability)
    offered = offered_profiles(qos_yaml, topic)
    if offered:
        if offered[0].reliability in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
            qos.reliability = offered[0].reliability
        if offered[0].durability in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
            qos.durability = offered[0].durability
    return qos
