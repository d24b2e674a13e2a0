# SPDX-License-Identifier: Apache-2.0
"""
MCAP bags that rosbag2 reads: writing, reading (also truncated files) and ROS 2 schemas.

The file layout is the one rosbag2's MCAP storage plugin writes, so ``ros2 bag info`` and
``ros2 bag play`` on a ROS install read our bags and we read theirs:

- header profile ``ros2``; one schema per message type, named ``pkg/msg/Type``, encoding
  ``ros2msg``, whose data is the type's ``.msg`` text followed, for every type it depends on
  (recursively), by a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text;
  the messages of an action (``pkg/action/A_FeedbackMessage`` on ``<action>/_action/feedback``,
  ``A_Goal``, ``A_Result``, ``A_Feedback``) have no ``.msg`` file: their text is their section
  of ``A.action``, and the FeedbackMessage's is rosidl's (``unique_identifier_msgs/UUID goal_id``,
  ``pkg/A_Feedback feedback``), so readers can decode the action's feedback too;
- one channel per topic, message encoding ``cdr``, with the rosbag2 metadata keys
  ``offered_qos_profiles`` (YAML) left empty by default;
- messages as CDR bytes exactly as rclpy serialises them (``raw=True`` subscriptions hand them
  over untouched); log_time and publish_time in nanoseconds since the epoch.

Chunks are zstd-compressed and closed at least every ``flush_period`` seconds, so a killed
recorder leaves a file readable up to its last closed chunk; :func:`read_bag` reads such a file
sequentially and reports that it was truncated. Nothing here imports rclpy.
"""

from dataclasses import dataclass
import importlib
import os
import re
import time
from typing import Dict, IO, Iterable, List, Optional, Tuple

ROS2_PROFILE = 'ros2'
SEPARATOR = '=' * 80


def split_type(type_name: str) -> Tuple[str, str, str]:
    """Split ``pkg/msg/Type`` (or ``pkg/Type``) into (package, interface kind, name)."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type must look like 'pkg/msg/Type', got {type_name!r}")
    return parts[0], parts[1], parts[2]


# The messages an action ``pkg/action/A`` defines, as the graph names them (``A_<part>``):
# goal, result and feedback are sections of A.action; the feedback topic
# ``<action>/_action/feedback`` carries ``A_FeedbackMessage`` (goal id + feedback).
ACTION_PARTS = ('Goal', 'Result', 'Feedback', 'FeedbackMessage')
_ACTION_SECTIONS = {'Goal': 0, 'Result': 1, 'Feedback': 2}


def _action_part(name: str) -> Optional[Tuple[str, str]]:
    """Split ``A_FeedbackMessage`` (or ``A_Goal``, ...) into (``A``, part); None otherwise."""
    for part in sorted(ACTION_PARTS, key=len, reverse=True):
        if name.endswith('_' + part) and len(name) > len(part) + 1:
            return name[:-len(part) - 1], part
    return None


def message_class(type_name: str) -> type:
    """
    Import the Python class of a message type named ``pkg/msg/Type`` (or ``pkg/Type``).

    Also the messages of an action, ``pkg/action/A_Goal``, ``_Result``, ``_Feedback`` and
    ``_FeedbackMessage`` (the type of the hidden topic ``<action>/_action/feedback``).
    """
    package, kind, name = split_type(type_name)
    try:
        module = importlib.import_module(f'{package}.{kind}')
    except ImportError as err:
        raise ValueError(f'message type {type_name!r} is not installed: {err}') from err
    if hasattr(module, name):
        return getattr(module, name)
    split = _action_part(name) if kind == 'action' else None
    if split is not None and hasattr(module, split[0]):
        action = getattr(module, split[0])
        return action.Impl.FeedbackMessage if split[1] == 'FeedbackMessage' \
            else getattr(action, split[1])
    raise ValueError(f'message type {type_name!r} is not installed: module {module.__name__!r} '
                     f'has no {name!r}')


def _share_text(package: str, kind: str, filename: str) -> Optional[str]:
    from ament_index_python.packages import get_package_share_directory
    path = os.path.join(get_package_share_directory(package), kind, filename)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return f.read()


def _msg_text(package: str, name: str) -> str:
    """
    Return the ``.msg`` text of ``package/name``: a message, or a message of an action.

    An action's goal, result and feedback are the sections of its ``.action`` file; its
    FeedbackMessage has no file anywhere: it is written as rosidl defines it (the goal's UUID
    and the feedback).
    """
    text = _share_text(package, 'msg', f'{name}.msg')
    if text is not None:
        return text
    split = _action_part(name)
    action = _share_text(package, 'action', f'{split[0]}.action') if split else None
    if action is None:
        raise ValueError(f'no definition of {package}/{name}: neither msg/{name}.msg nor an '
                         f'action of package {package} (expected pkg/msg/Type or '
                         f'pkg/action/Action_{{{",".join(ACTION_PARTS)}}})')
    if split[1] == 'FeedbackMessage':
        return (f'unique_identifier_msgs/UUID goal_id\n'
                f'{package}/{split[0]}_Feedback feedback\n')
    sections = re.split(r'^---[ \t]*$', action, flags=re.MULTILINE)
    return sections[_ACTION_SECTIONS[split[1]]].strip('\n') + '\n'


def _dependencies(package: str, name: str, text: str) -> List[str]:
    """Return the message types ``pkg/Type`` that the fields of a .msg text use, in order."""
    from rosbags.interfaces import Nodetype
    from rosbags.typesys import get_types_from_msg
    from rosbags.typesys.msg import denormalize_msgtype
    (_, fields), = get_types_from_msg(text, f'{package}/msg/{name}').values()
    found = []
    for _, (node, arg) in fields:
        if node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            node, arg = arg[0]
        if node == Nodetype.NAME:
            found.append(denormalize_msgtype(arg))
    return found


def schema_text(type_name: str) -> str:
    """
    Return the ``ros2msg`` schema of a type: its .msg text and every dependency's.

    The texts are the installed files as they are (comments, default values), as rosbag2's
    recorder writes them; rosbags' parser finds each text's dependencies. rosbags'
    ``generate_msgdef`` is not used: it writes each definition anew from the parsed fields,
    without comments, default values or the quotes of string constants.
    """
    message_class(type_name)  # ValueError for a type that is not installed
    package, _, name = split_type(type_name)
    text = _msg_text(package, name)
    parts = [text]
    seen = {f'{package}/{name}'}
    pending = _dependencies(package, name, text)
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_package, dep_name = dep.split('/')
        dep_text = _msg_text(dep_package, dep_name)
        parts.append(f'{SEPARATOR}\nMSG: {dep}\n{dep_text}')
        pending.extend(_dependencies(dep_package, dep_name, dep_text))
    return '\n'.join(p.rstrip('\n') for p in parts) + '\n'


class BagWriter:
    """
    Append CDR messages to an MCAP file laid out as rosbag2 writes it.

    ``flush_period`` [s] (an attribute, may be changed at any time): the open chunk is closed
    and written at least this often, which bounds what a killed process loses.
    """

    def __init__(self, path: str, chunk_size: int = 256 * 1024,
                 flush_period: float = 1.0) -> None:
        from mcap.writer import CompressionType, Writer
        self.path = path
        self._file: IO[bytes] = open(path, 'wb')
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=ROS2_PROFILE, library='pegflex recorder')
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._sequence: Dict[int, int] = {}
        self.flush_period = flush_period
        self._last_flush = time.monotonic()
        self._unflushed = False
        self.messages = 0

    def add_topic(self, topic: str, type_name: str, qos_yaml: str = '') -> None:
        """Register a topic (once); its schema is written the first time its type is seen."""
        if topic in self._channels:
            return
        package, kind, name = split_type(type_name)
        full = f'{package}/{kind}/{name}'
        if full not in self._schemas:
            self._schemas[full] = self._writer.register_schema(
                name=full, encoding='ros2msg', data=schema_text(full).encode())
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[full],
            metadata={'offered_qos_profiles': qos_yaml})

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialised message of a registered topic."""
        channel = self._channels[topic]
        sequence = self._sequence.get(channel, 0)
        self._sequence[channel] = sequence + 1
        self._writer.add_message(channel_id=channel, log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns or log_time_ns,
                                 sequence=sequence)
        self.messages += 1
        self._unflushed = True
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush when messages arrived and the last flush is ``flush_period`` old."""
        if self._unflushed and time.monotonic() - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push it to the file."""
        self._writer.flush()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()
        self._unflushed = False

    def close(self) -> None:
        """Write the summary and close the file."""
        self._writer.finish()
        self._file.close()


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, ROS type ``pkg/msg/Type``, CDR bytes and times [ns]."""

    topic: str
    type_name: str
    data: bytes
    log_time: int
    publish_time: int
    qos_yaml: str = ''


@dataclass(frozen=True)
class Bag:
    """A whole bag in log-time order; ``truncated`` when the file ended before its summary."""

    path: str
    profile: str
    messages: List[BagMessage]
    truncated: bool

    def topics(self) -> Dict[str, str]:
        """Return topic -> type name."""
        return {m.topic: m.type_name for m in self.messages}


def read_bag(path: str, topics: Optional[Iterable[str]] = None) -> Bag:
    """
    Read every message of an MCAP file, sequentially, stopping cleanly at a truncation.

    Works for the bags this package writes and for rosbag2's (or any ``ros2``-profile writer's);
    raises ValueError for a file that is not an MCAP or not a ROS 2 bag.
    """
    import struct

    from mcap.exceptions import McapError
    from mcap.records import Channel, Header, Message, Schema
    from mcap.stream_reader import StreamReader
    import zstandard
    wanted = set(topics) if topics else None
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    messages: List[BagMessage] = []
    profile = None
    truncated = False
    with open(path, 'rb') as f:
        records = StreamReader(f).records
        try:
            for record in records:
                if isinstance(record, Header):
                    profile = record.profile
                    if profile != ROS2_PROFILE:
                        raise ValueError(f"{path} has MCAP profile {profile!r}, expected 'ros2'")
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if wanted is not None and channel.topic not in wanted:
                        continue
                    schema = schemas.get(channel.schema_id)
                    if schema is None or channel.message_encoding != 'cdr':
                        raise ValueError(f'{path}: topic {channel.topic} is not CDR with a '
                                         'schema')
                    messages.append(BagMessage(
                        channel.topic, schema.name, bytes(record.data), record.log_time,
                        record.publish_time, channel.metadata.get('offered_qos_profiles', '')))
        except (McapError, EOFError, struct.error, zstandard.ZstdError) as err:
            if profile is None:
                from pegflex_executor.recover import MAGIC      # stdlib only: no cycle
                with open(path, 'rb') as f:
                    start = f.read(len(MAGIC))
                if start != MAGIC:      # the library prints the bytes as a tuple of numbers
                    raise ValueError(f'{path} is not an MCAP file: it starts with {start!r}, '
                                     f"not MCAP's magic {MAGIC!r}") from err
                raise ValueError(f'{path} is not an MCAP file: {err}') from err
            truncated = True
    messages.sort(key=lambda m: m.log_time)
    return Bag(path, profile, messages, truncated)
