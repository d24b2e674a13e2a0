# SPDX-License-Identifier: Apache-2.0
"""
The acknowledgement file: the count of acknowledged experiences, kept outside SQLite's WAL.

Why a second count: SQLite's WAL recovery stops at the first frame whose checksum fails and
drops that frame's commit and every later one. The store's ``counter`` table is written in the
same commits as the rows, so a WAL damaged by a crash loses rows and their count alike and the
two still agree. A file SQLite never touches keeps the count whatever happens to the WAL; a
store holding fewer rows than it says has lost acknowledged experiences.

The file is ``<store>.acks`` next to the store (``experiences.sqlite.acks``), a sequence of
fixed-size ASCII records of :data:`RECORD_SIZE` bytes, one per line::

    acked 00000000000000000100 crc 1a2b3c4d

the acknowledged total as 20 decimal digits, then ``zlib.crc32`` of the ``acked <digits>`` part
in 8 hex digits. A record is appended and fsynced after each commit, before the store's call
returns (so before the server acknowledges). Reading takes the largest valid record: a torn or
garbled record (what a crash during an append leaves) fails its crc and is ignored, and the
totals only grow between rewrites. The file is rewritten to one record (a temporary file,
fsync, rename, fsync of the directory) when the store is opened and when it grows past
:data:`COMPACT_SIZE`, so it stays small.
"""

import os
import re
import tempfile
from typing import Optional
import zlib

SUFFIX = '.acks'
RECORD_SIZE = 40
COMPACT_SIZE = 1 << 20
_RECORD = re.compile(rb'(acked (\d{20})) crc ([0-9a-f]{8})')


def record(total: int) -> bytes:
    """Return the record of ``total`` acknowledged experiences (:data:`RECORD_SIZE` bytes)."""
    head = b'acked %020d' % total
    return head + b' crc %08x\n' % zlib.crc32(head)


def parse(data: bytes) -> Optional[int]:
    """Return the largest valid total in ``data`` (None: no valid record)."""
    best = None
    for line in data.split(b'\n'):
        m = _RECORD.fullmatch(line)
        if m and int(m.group(3), 16) == zlib.crc32(m.group(1)):
            best = max(best or 0, int(m.group(2)))
    return best


def _fsync_directory(directory: str) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_quietly(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


class AckFile:
    """
    The ``<store>.acks`` file of one store, held open for appending.

    :param store_path: the store's database file; the acknowledgement file is next to it.
    """

    def __init__(self, store_path: str) -> None:
        self.path = store_path + SUFFIX
        self._fd: Optional[int] = None
        self._size = 0

    def read(self) -> Optional[int]:
        """Return the acknowledged total the file holds (None: no file or no valid record)."""
        try:
            with open(self.path, 'rb') as f:
                return parse(f.read())
        except FileNotFoundError:
            return None

    def rewrite(self, total: int) -> None:
        """
        Replace the file atomically by the one record ``total`` (OSError on failure).

        The temporary file has a name of its own (``mkstemp``): processes opening one store at
        the same time each rename their own file, never one another's.
        """
        self.close()
        directory = os.path.dirname(self.path) or '.'
        fd, tmp = tempfile.mkstemp(prefix=os.path.basename(self.path) + '.', suffix='.tmp',
                                   dir=directory)
        try:
            try:
                os.fchmod(fd, 0o644)
                os.write(fd, record(total))
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except BaseException:
            _remove_quietly(tmp)
            raise
        _fsync_directory(directory)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        self._size = RECORD_SIZE

    def append(self, total: int) -> None:
        """
        Append ``total`` and fsync it; compact the file once it exceeds COMPACT_SIZE.

        When another process has replaced the file since it was opened here (a second writer
        opening the store rewrites it), the append went to the replaced file: it is rewritten
        with ``total``, so the count on disk never misses this commit.
        """
        if self._fd is None or self._size >= COMPACT_SIZE:
            self.rewrite(total)
            return
        self._size += os.write(self._fd, record(total))
        os.fsync(self._fd)
        if not self._still_the_file():
            self.rewrite(total)

    def _still_the_file(self) -> bool:
        try:
            found = os.stat(self.path)
        except FileNotFoundError:
            return False
        held = os.fstat(self._fd)
        return (found.st_dev, found.st_ino) == (held.st_dev, held.st_ino)

    def close(self) -> None:
        """Close the file (every appended record is already on disk)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
