# SPDX-License-Identifier: Apache-2.0
"""
The durable experience store: one SQLite file (stdlib sqlite3, WAL journal).

Every insertion attempt is kept, successful or not (failures feed the success statistics;
only successes become particles of the density). A write is durable once :meth:`add` or
:meth:`add_many` has returned: each call is one transaction committed with
``synchronous=FULL``, so the commit has reached the disk (WAL fsync) before the call returns.

Schema (``schema_version`` 2)::

    meta(key TEXT PRIMARY KEY, value TEXT)
        feature_dimension   decimal integer, written by the first experience
        schema_version, created_at (unix seconds)
        accepted_loss       the last counter/row difference accepted (see open_store)
    experiences(id INTEGER PRIMARY KEY, object_id TEXT, features BLOB (d float64, little
        endian), cp_x REAL, cp_z REAL, cp_pitch REAL, success INTEGER 0|1,
        min_clearance REAL [m], source TEXT 'sim'|'real', created_at REAL [unix s])
    counter(name TEXT PRIMARY KEY, value INTEGER)
        acknowledged        rows ever committed through this module, incremented in the
                            transaction that inserts them (exactly as durable as the rows)

Version 1 had no counter table; opening such a store creates it from the row count
(:attr:`ExperienceStore.counter_initialised`). A row count that differs from ``acknowledged``
means rows were lost or written behind the store's back (:meth:`ExperienceStore.integrity`).

Because the counter shares the rows' transactions, it cannot see whole commits dropped (a WAL
damaged after a crash: recovery stops at the first bad frame and loses every later commit,
counter updates included). So the acknowledged total is also kept outside SQLite, in the file
``<store>.acks`` next to the store (:mod:`pegflex_learning.acks`), appended and fsynced after
each commit before the call returns. The acknowledged count is the larger of the two; fewer
rows than that is a loss. A file behind the counter (a crash between commit and append) is
brought up to date at open; a store without one gets it from its row count
(:attr:`ExperienceStore.acks_initialised`). Copy the ``.acks`` file with the store.

Bounds (:class:`Bounds`): an experience whose cp lies outside the density's search box, whose
min_clearance or features exceed a physical bound, is refused (:class:`OutOfBounds`) when the
store was opened with bounds; it never reaches the density.

Exchange format (:meth:`ExperienceStore.export` / :meth:`ExperienceStore.import_`), chosen by
the file name's ending:

``.npz`` (numpy, ``format = 'pegflex_experiences'``, ``format_version = 1``), n experiences,
dimension d: ``object_id (n,) str``, ``features (n, d) float64``, ``cp (n, 3) float64``
(x, z, pitch, normalised), ``success (n,) bool``, ``min_clearance (n,) float64 [m]``,
``source (n,) str``, ``created_at (n,) float64 [unix s]``, ``feature_dimension () int64``.

``.csv`` (UTF-8, one header line): ``object_id,source,success,min_clearance,cp_x,cp_z,
cp_pitch,created_at,f0,f1,...,f{d-1}`` with success as 0/1 and floats written with repr
precision.
"""

import csv
from dataclasses import dataclass, field
import math
import os
import sqlite3
import threading
import time
from typing import Iterable, List, Optional, Sequence, Tuple
import urllib.parse

import numpy as np

from .acks import AckFile

SOURCES = ('sim', 'real')
SCHEMA_VERSION = 2
NPZ_FORMAT = 'pegflex_experiences'
SQLITE_MAGIC = b'SQLite format 3\x00'

_TABLES = (
    'CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)',
    """CREATE TABLE IF NOT EXISTS experiences (
    id INTEGER PRIMARY KEY,
    object_id TEXT NOT NULL,
    features BLOB NOT NULL,
    cp_x REAL NOT NULL,
    cp_z REAL NOT NULL,
    cp_pitch REAL NOT NULL,
    success INTEGER NOT NULL CHECK (success IN (0, 1)),
    min_clearance REAL NOT NULL,
    source TEXT NOT NULL CHECK (source IN ('sim', 'real')),
    created_at REAL NOT NULL
)""",
    'CREATE TABLE IF NOT EXISTS counter (name TEXT PRIMARY KEY, value INTEGER NOT NULL)',
)
_COUNT_UP = "UPDATE counter SET value = value + ? WHERE name = 'acknowledged'"


class StoreRefused(RuntimeError):
    """The file cannot be used as an experience store; the message names the path and why."""


class OutOfBounds(ValueError):
    """
    A value outside its physical bounds; the message names the field, value and range.

    :param field: the offending field (``cp.x``, ``min_clearance``, ``features[3]``, ...).
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class Bounds:
    """
    The physical bounds of an experience, inclusive; anything outside is refused.

    :param cp_lower: (3,) float, lowest normalised cp (x, z, pitch): the search box of the
        density, since a particle outside it is never searched and distorts the weights.
    :param cp_upper: (3,) float, highest normalised cp.
    :param max_clearance: [m] largest min_clearance. 0.05 m: the clearance inside a hole is at
        most half its larger opening (15 mm in the cell of cell_geometry.yaml, 30 x 14 mm),
        so 0.05 m leaves room for larger holes and refuses values off by orders of magnitude.
    :param max_feature: [-] largest feature value; features are displacement norms divided
        by the free length, so they are >= 0. A point at arc length s of an inextensible
        object clamped at one end stays within s of the clamp, so its displacement is at most
        2 s plus the thickness: f <= 2 + thickness / free_length, about 2 for any real strip
        (the paper's strips: under 0.5). 10 leaves a wide margin for linear beam models taken
        beyond their range.
    """

    cp_lower: Tuple[float, float, float] = (-0.5, -0.5, -0.5)
    cp_upper: Tuple[float, float, float] = (1.5, 1.5, 1.5)
    max_clearance: float = 0.05
    max_feature: float = 10.0

    def __post_init__(self) -> None:
        lo = np.asarray(self.cp_lower, dtype=np.float64)
        hi = np.asarray(self.cp_upper, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not (hi > lo).all():
            raise ValueError(f'cp bounds must be 3 values each with upper > lower, got '
                             f'{lo.tolist()} .. {hi.tolist()}')
        if not (self.max_clearance > 0.0 and self.max_feature > 0.0):
            raise ValueError('max_clearance and max_feature must be > 0')
        object.__setattr__(self, 'cp_lower', tuple(float(v) for v in lo))
        object.__setattr__(self, 'cp_upper', tuple(float(v) for v in hi))

    def check(self, features: np.ndarray, cp: np.ndarray, min_clearance: np.ndarray,
              row: Optional[int] = None) -> None:
        """
        Raise OutOfBounds for the first value outside the bounds.

        :param features: (n, d) or (d,) float, [-].
        :param cp: (n, 3) or (3,) float, normalised (x, z, pitch).
        :param min_clearance: (n,) or () float, [m].
        :param row: index named in the message for a single experience (None: none).
        """
        feats = np.atleast_2d(np.asarray(features, dtype=np.float64))
        cps = np.atleast_2d(np.asarray(cp, dtype=np.float64))
        clear = np.atleast_1d(np.asarray(min_clearance, dtype=np.float64))

        def where(i: int) -> str:
            k = i if row is None and len(cps) > 1 else row
            return '' if k is None else f' (row {k})'
        lo, hi = np.asarray(self.cp_lower), np.asarray(self.cp_upper)
        bad = (cps < lo) | (cps > hi)
        if bad.any():
            i, k = np.argwhere(bad)[0]
            axis = ('x', 'z', 'pitch')[k]
            raise OutOfBounds(f'cp.{axis}', f'cp.{axis} = {float(cps[i, k])!r} is outside the '
                              f'search box [{float(lo[k])!r}, {float(hi[k])!r}]{where(i)}')
        bad = clear > self.max_clearance
        if bad.any():
            i = int(np.argmax(bad))
            raise OutOfBounds('min_clearance',
                              f'min_clearance = {float(clear[i])!r} m is outside [0, '
                              f'{self.max_clearance!r}] m{where(i)}')
        bad = (feats < 0.0) | (feats > self.max_feature)
        if bad.any():
            i, k = np.argwhere(bad)[0]
            raise OutOfBounds(f'features[{k}]',
                              f'features[{k}] = {float(feats[i, k])!r} is outside [0, '
                              f'{self.max_feature!r}]{where(i)}')


@dataclass
class Experience:
    """
    One insertion attempt.

    :param object_id: the object's id (non-empty).
    :param features: (d,) float, [-], the object's feature vector.
    :param cp: (3,) float, [-], the normalised control point (x, z, pitch).
    :param success: whether the insertion succeeded.
    :param min_clearance: [m] minimal clearance over the motion, >= 0 (kept for failures too).
    :param source: ``'sim'`` or ``'real'``.
    :param created_at: [unix s] when it was recorded (now when left at 0).
    """

    object_id: str
    features: np.ndarray
    cp: np.ndarray
    success: bool
    min_clearance: float = 0.0
    source: str = 'sim'
    created_at: float = field(default=0.0)

    def __post_init__(self) -> None:
        self.features = np.asarray(self.features, dtype=np.float64).reshape(-1)
        self.cp = np.asarray(self.cp, dtype=np.float64).reshape(-1)
        self.success = bool(self.success)
        self.min_clearance = float(self.min_clearance)
        self.created_at = float(self.created_at) or time.time()
        validate(self)


def validate(exp: Experience, feature_dimension: Optional[int] = None,
             bounds: Optional['Bounds'] = None) -> None:
    """
    Raise ValueError naming what is wrong with ``exp`` and what was expected.

    Checked in this order: values (non-empty id, finite numbers, clearance >= 0, source), the
    feature dimension (when given), then the physical ``bounds`` (OutOfBounds, when given).
    """
    if not isinstance(exp.object_id, str) or not exp.object_id:
        raise ValueError('object_id must be a non-empty string')
    if exp.features.size == 0:
        raise ValueError('features must hold at least one value')
    if not np.all(np.isfinite(exp.features)):
        raise ValueError('features must be finite (no NaN or inf)')
    if exp.cp.shape != (3,) or not np.all(np.isfinite(exp.cp)):
        raise ValueError(f'cp must be 3 finite values (x, z, pitch), got {exp.cp.tolist()}')
    if not math.isfinite(exp.min_clearance) or exp.min_clearance < 0.0:
        raise ValueError(f'min_clearance must be a finite value >= 0 m, got {exp.min_clearance}')
    if exp.source not in SOURCES:
        raise ValueError(f'source must be one of {SOURCES}, got {exp.source!r}')
    if feature_dimension is not None and exp.features.size != feature_dimension:
        raise ValueError(f'features have dimension {exp.features.size}, the store holds '
                         f'dimension {feature_dimension}')
    if bounds is not None:
        bounds.check(exp.features, exp.cp, exp.min_clearance)


@dataclass(frozen=True)
class ExperienceArrays:
    """
    Column view of many experiences (what the density is built from).

    ``object_id (n,) str``, ``features (n, d) float64``, ``cp (n, 3) float64``,
    ``success (n,) bool``, ``min_clearance (n,) float64 [m]``, ``source (n,) str``,
    ``created_at (n,) float64 [unix s]``.
    """

    object_id: np.ndarray
    features: np.ndarray
    cp: np.ndarray
    success: np.ndarray
    min_clearance: np.ndarray
    source: np.ndarray
    created_at: np.ndarray

    def __len__(self) -> int:
        return int(self.cp.shape[0])

    def experiences(self) -> List[Experience]:
        """Return the rows as Experience objects."""
        return [Experience(str(self.object_id[i]), self.features[i], self.cp[i],
                           bool(self.success[i]), float(self.min_clearance[i]),
                           str(self.source[i]), float(self.created_at[i]))
                for i in range(len(self))]

    @staticmethod
    def from_experiences(exps: Sequence[Experience], dimension: int = 0) -> 'ExperienceArrays':
        """Stack Experience objects into columns (``dimension`` shapes an empty result)."""
        d = exps[0].features.size if exps else dimension
        return ExperienceArrays(
            np.array([e.object_id for e in exps], dtype=str),
            np.array([e.features for e in exps], dtype=np.float64).reshape(len(exps), d),
            np.array([e.cp for e in exps], dtype=np.float64).reshape(len(exps), 3),
            np.array([e.success for e in exps], dtype=bool),
            np.array([e.min_clearance for e in exps], dtype=np.float64),
            np.array([e.source for e in exps], dtype=str),
            np.array([e.created_at for e in exps], dtype=np.float64))


def _reason(error: sqlite3.Error) -> str:
    text = str(error)
    if 'readonly' in text or 'read-only' in text:
        return f'cannot write ({text}); the server needs a writable file and directory'
    if 'not a database' in text or 'malformed' in text:
        return f'not a readable SQLite database ({text})'
    return text


def _check_path(path: str, create_directory: bool) -> bool:
    """Refuse what cannot be a store before SQLite sees it; return whether it is created."""
    directory = os.path.dirname(path)
    if os.path.isdir(path):
        raise StoreRefused(f'{path}: is a directory, not a store file')
    if not os.path.isdir(directory):
        if not create_directory:
            raise StoreRefused(f'{path}: the directory {directory} does not exist')
        try:
            os.makedirs(directory, exist_ok=True)
        except OSError as e:
            raise StoreRefused(f'{path}: cannot create its directory ({e.strerror})') from None
    if not os.path.exists(path):
        if not os.access(directory, os.W_OK | os.X_OK):
            raise StoreRefused(f'{path}: cannot create a store in {directory} (not writable)')
        return True
    try:
        with open(path, 'rb') as f:
            head = f.read(len(SQLITE_MAGIC))
    except OSError as e:
        raise StoreRefused(f'{path}: cannot read it ({e.strerror})') from None
    if not head:
        raise StoreRefused(f'{path}: 0 bytes, not a pegflex store (an empty file is what an '
                           'interrupted copy leaves; remove it to start a new store)')
    if head != SQLITE_MAGIC:
        raise StoreRefused(f'{path}: not an SQLite database (the file starts with '
                           f'{head[:8]!r}), not a pegflex store')
    return False


class ExperienceStore:
    """
    Experiences in one SQLite file (WAL); safe to share between threads of one process.

    Opening refuses (:class:`StoreRefused`, one line naming the path and the reason) a path that
    is a directory, a directory that is missing (unless ``create_directory``), a file that is
    empty (0 bytes: what an interrupted copy leaves, never initialised over), a file that is not
    SQLite or an SQLite database without the store's tables, and a store it cannot write.

    A store opened ``read_only`` (what a reader in another process should use: an evaluation
    worker, a tool that loads the density) never writes: not the database, not the ``.acks``
    file; it refuses a path that does not exist and every call that would write.

    :param path: the database file, created if missing.
    :param bounds: physical bounds every added experience must meet (None: no bounds).
    :param create_directory: create the file's directory when it is missing.
    :param read_only: open an existing store for reading only.
    """

    def __init__(self, path: str, bounds: Optional[Bounds] = None,
                 create_directory: bool = True, read_only: bool = False) -> None:
        self.path = os.path.abspath(os.path.expanduser(str(path)))
        self.bounds = bounds
        self.read_only = read_only
        self._lock = threading.Lock()
        if read_only and not os.path.exists(self.path):
            raise StoreRefused(f'{self.path}: does not exist (a store opened read-only must '
                               'exist)')
        self.created = _check_path(self.path, create_directory and not read_only)
        #: True when the store had no counter (schema 1) and it was made from the row count.
        self.counter_initialised = False
        #: True when an existing store had no ``.acks`` file and it was made from the row count.
        self.acks_initialised = False
        self._acks = AckFile(self.path)
        #: The acknowledged total of the ``.acks`` file, brought up to the counter at open.
        self.acks_total = 0
        self._db = None
        if read_only:
            self._open_read_only()
            return
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False,
                                       timeout=30.0)
            if not self.created:
                tables = {r[0] for r in self._db.execute(
                    "SELECT name FROM sqlite_master WHERE type='table'")}
                if not {'meta', 'experiences'} <= tables:
                    raise StoreRefused(f'{self.path}: an SQLite database but not a pegflex '
                                       f'experience store (tables {sorted(tables)})')
            mode = self._db.execute('PRAGMA journal_mode=WAL').fetchone()[0]
            if mode.lower() != 'wal':
                raise StoreRefused(f'{self.path}: SQLite refused WAL journal mode (got {mode})')
            self._db.execute('PRAGMA synchronous=FULL')
            with self._transaction():
                for table in _TABLES:
                    self._db.execute(table)
                self._db.execute('INSERT OR IGNORE INTO meta VALUES (?, ?)',
                                 ('created_at', repr(time.time())))
                if self._db.execute("SELECT value FROM counter WHERE name='acknowledged'"
                                    ).fetchone() is None:
                    rows = self._db.execute('SELECT COUNT(*) FROM experiences').fetchone()[0]
                    self._db.execute("INSERT INTO counter VALUES ('acknowledged', ?)", (rows,))
                    self.counter_initialised = not self.created
                self._db.execute('INSERT OR REPLACE INTO meta VALUES (?, ?)',
                                 ('schema_version', str(SCHEMA_VERSION)))
            self._dimension = self._read_dimension()
            self._open_acks()
        except StoreRefused:
            self._close_quietly()
            raise
        except sqlite3.Error as e:
            self._close_quietly()
            raise StoreRefused(f'{self.path}: {_reason(e)}') from None

    def _open_read_only(self) -> None:
        uri = 'file:' + urllib.parse.quote(self.path) + '?mode=ro'
        try:
            self._db = sqlite3.connect(uri, uri=True, isolation_level=None,
                                       check_same_thread=False, timeout=30.0)
            tables = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
            if not {'meta', 'experiences'} <= tables:
                raise StoreRefused(f'{self.path}: an SQLite database but not a pegflex '
                                   f'experience store (tables {sorted(tables)})')
            self._dimension = self._read_dimension()
            counter = (self._counter() if 'counter' in tables else
                       self._db.execute('SELECT COUNT(*) FROM experiences').fetchone()[0])
        except StoreRefused:
            self._close_quietly()
            raise
        except sqlite3.Error as e:
            self._close_quietly()
            raise StoreRefused(f'{self.path}: {_reason(e)}') from None
        self.acks_total = max(self._acks.read() or 0, counter)

    def _writable(self) -> None:
        if self.read_only:
            raise StoreRefused(f'{self.path}: opened read-only; open it without read_only '
                               'to write')

    def _open_acks(self) -> None:
        """Read the ``.acks`` total, never lowering it, and compact the file to one record."""
        counter = self._counter()
        # a new store replaces what a removed store may have left
        found = 0 if self.created else self._acks.read()
        if found is None:
            found = self._db.execute('SELECT COUNT(*) FROM experiences').fetchone()[0]
            self.acks_initialised = True
        self.acks_total = max(found, counter)
        try:
            self._acks.rewrite(self.acks_total)
        except OSError as e:
            raise StoreRefused(f'{self._acks.path}: cannot write the count of acknowledged '
                               f'experiences ({e.strerror})') from None

    def _counter(self) -> int:
        return int(self._db.execute(
            "SELECT value FROM counter WHERE name='acknowledged'").fetchone()[0])

    def _acknowledge(self) -> None:
        """Append the committed total to the ``.acks`` file (fsynced) before a call returns."""
        self.acks_total = self._counter()
        self._acks.append(self.acks_total)

    def _close_quietly(self) -> None:
        self._acks.close()
        if self._db is not None:
            self._db.close()
            self._db = None

    # -- transactions -------------------------------------------------------------------------

    def _transaction(self):
        store = self

        class _Tx:
            def __enter__(self):
                store._db.execute('BEGIN IMMEDIATE')

            def __exit__(self, exc_type, exc, tb):
                store._db.execute('COMMIT' if exc_type is None else 'ROLLBACK')
                return False
        return _Tx()

    def _read_dimension(self) -> Optional[int]:
        row = self._db.execute("SELECT value FROM meta WHERE key='feature_dimension'").fetchone()
        return int(row[0]) if row else None

    # -- public API ---------------------------------------------------------------------------

    @property
    def acks_path(self) -> str:
        """Return the path of the ``.acks`` file (the store's path + ``.acks``)."""
        return self._acks.path

    @property
    def feature_dimension(self) -> Optional[int]:
        """Return the store's feature dimension (None until the first experience)."""
        return self._dimension

    def metadata(self) -> dict:
        """Return the meta table as a dict of strings."""
        with self._lock:
            return dict(self._db.execute('SELECT key, value FROM meta').fetchall())

    def set_metadata(self, key: str, value: str) -> None:
        """Write one metadata entry (not ``feature_dimension``, which the store owns)."""
        self._writable()
        if key == 'feature_dimension':
            raise ValueError('feature_dimension is set by the first experience')
        with self._lock, self._transaction():
            self._db.execute('INSERT OR REPLACE INTO meta VALUES (?, ?)', (key, str(value)))

    def add(self, exp: Experience) -> int:
        """Commit one experience durably; return its row id (ValueError when invalid)."""
        with self._lock:
            return self._insert([exp])[0]

    def add_many(self, exps: Iterable[Experience]) -> int:
        """Commit many experiences in one transaction (all or none); return how many."""
        exps = list(exps)
        with self._lock:
            return len(self._insert(exps))

    def _insert(self, exps: Sequence[Experience]) -> List[int]:
        self._writable()
        if not exps:
            return []
        dim = self._dimension
        for exp in exps:
            validate(exp, dim, self.bounds)
            dim = exp.features.size
        ids = []
        with self._transaction():
            if self._dimension is None:
                self._db.execute('INSERT INTO meta VALUES (?, ?)', ('feature_dimension', str(dim)))
            for e in exps:
                cur = self._db.execute(
                    'INSERT INTO experiences (object_id, features, cp_x, cp_z, cp_pitch, success,'
                    ' min_clearance, source, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)',
                    (e.object_id, e.features.astype('<f8').tobytes(), float(e.cp[0]),
                     float(e.cp[1]), float(e.cp[2]), int(e.success), e.min_clearance, e.source,
                     e.created_at))
                ids.append(cur.lastrowid)
            self._db.execute(_COUNT_UP, (len(exps),))
        self._dimension = dim
        self._acknowledge()
        return ids

    def add_arrays(self, arrays: ExperienceArrays) -> int:
        """Commit column data (e.g. a large simulated sweep) in one transaction."""
        self._writable()
        n = len(arrays)
        if n == 0:
            return 0
        feats = np.ascontiguousarray(arrays.features, dtype='<f8').reshape(n, -1)
        d = feats.shape[1]
        with self._lock:
            if self._dimension is not None and d != self._dimension:
                raise ValueError(f'features have dimension {d}, the store holds dimension '
                                 f'{self._dimension}')
            cp = np.asarray(arrays.cp, dtype=np.float64).reshape(n, 3)
            clear = np.asarray(arrays.min_clearance, dtype=np.float64).reshape(n)
            if not (np.isfinite(feats).all() and np.isfinite(cp).all()
                    and np.isfinite(clear).all() and (clear >= 0).all()):
                raise ValueError('features, cp and min_clearance must be finite, clearance >= 0')
            bad = set(np.unique(arrays.source).tolist()) - set(SOURCES)
            if bad:
                raise ValueError(f'source must be one of {SOURCES}, got {sorted(bad)}')
            if any(not str(o) for o in np.unique(arrays.object_id)):
                raise ValueError('object_id must be non-empty')
            if self.bounds is not None:
                self.bounds.check(feats, cp, clear)
            now = time.time()
            created = np.where(np.asarray(arrays.created_at) > 0, arrays.created_at, now)
            rows = ((str(arrays.object_id[i]), feats[i].tobytes(), float(cp[i, 0]),
                     float(cp[i, 1]), float(cp[i, 2]), int(bool(arrays.success[i])),
                     float(clear[i]), str(arrays.source[i]), float(created[i]))
                    for i in range(n))
            with self._transaction():
                if self._dimension is None:
                    self._db.execute('INSERT INTO meta VALUES (?, ?)',
                                     ('feature_dimension', str(d)))
                self._db.executemany(
                    'INSERT INTO experiences (object_id, features, cp_x, cp_z, cp_pitch, success,'
                    ' min_clearance, source, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)',
                    rows)
                self._db.execute(_COUNT_UP, (n,))
            self._dimension = d
            self._acknowledge()
        return n

    def count(self, success: Optional[bool] = None) -> int:
        """Return how many experiences are stored (all, or only successes / failures)."""
        with self._lock:
            if success is None:
                return self._db.execute('SELECT COUNT(*) FROM experiences').fetchone()[0]
            return self._db.execute('SELECT COUNT(*) FROM experiences WHERE success=?',
                                    (int(success),)).fetchone()[0]

    def integrity(self) -> 'Integrity':
        """
        Run SQLite's quick_check and compare the acknowledged count with the rows.

        The acknowledged count is the larger of the counter table and the ``.acks`` file: the
        file outlives commits a damaged WAL drops, the table is ahead of the file only between a
        commit and its append.
        """
        with self._lock:
            try:
                check = [r[0] for r in self._db.execute('PRAGMA quick_check')]
                rows = self._db.execute('SELECT COUNT(*) FROM experiences').fetchone()[0]
                successes = self._db.execute(
                    'SELECT COUNT(*) FROM experiences WHERE success=1').fetchone()[0]
                counter = self._counter()
            except sqlite3.Error as e:
                raise StoreRefused(f'{self.path}: {_reason(e)}') from None
        return Integrity('; '.join(check[:3]), max(counter, self.acks_total), int(rows),
                         int(successes), counter)

    def accept_rows(self) -> None:
        """
        Set both counts to the rows present, noting the difference in meta accepted_loss.

        The meta entry reads ``counter <acknowledged>, rows <present> at <unix s>``, the
        acknowledged count being the larger of the counter table and the ``.acks`` file.
        """
        self._writable()
        with self._lock:
            with self._transaction():
                rows = self._db.execute('SELECT COUNT(*) FROM experiences').fetchone()[0]
                counter = max(self._counter(), self.acks_total)
                self._db.execute('INSERT OR REPLACE INTO meta VALUES (?, ?)', (
                    'accepted_loss', f'counter {counter}, rows {rows} at {time.time():.0f}'))
                self._db.execute("UPDATE counter SET value = ? WHERE name = 'acknowledged'",
                                 (rows,))
            try:
                self._acks.rewrite(rows)
            except OSError as e:
                raise StoreRefused(f'{self._acks.path}: cannot write the count of acknowledged '
                                   f'experiences ({e.strerror})') from None
            self.acks_total = rows

    def objects(self) -> List[str]:
        """Return the distinct object ids, sorted."""
        with self._lock:
            return [r[0] for r in self._db.execute(
                'SELECT DISTINCT object_id FROM experiences ORDER BY object_id')]

    def arrays(self, success_only: bool = False) -> ExperienceArrays:
        """Return every experience (or only successes) as columns, in insertion order."""
        query = ('SELECT object_id, features, cp_x, cp_z, cp_pitch, success, min_clearance, '
                 'source, created_at FROM experiences')
        if success_only:
            query += ' WHERE success=1'
        query += ' ORDER BY id'
        with self._lock:
            rows = self._db.execute(query).fetchall()
            d = self._dimension or 0
        return _rows_to_arrays(rows, d)

    def particles(self) -> Tuple[List[str], np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the successes' (object ids, features (n, d), cp (n, 3), min_clearance (n,)).

        In insertion order; what a density is built from, read with only the columns it needs
        (at 1M rows on the shared benchmark machine: 4.6-5.4 s against 5.6-6.8 s for
        :meth:`arrays`; SQLite's row-by-row fetch is most of either).
        """
        with self._lock:
            rows = self._db.execute(
                'SELECT object_id, features, cp_x, cp_z, cp_pitch, min_clearance FROM '
                'experiences WHERE success=1 ORDER BY id').fetchall()
            d = self._dimension or 0
        n = len(rows)
        if n == 0:
            return [], np.zeros((0, d)), np.zeros((0, 3)), np.zeros(0)
        ids, feats, x, z, pitch, clear = _columns(rows, 6)
        features = np.frombuffer(b''.join(feats), dtype='<f8').reshape(n, d).astype(np.float64)
        cp = np.column_stack([np.array(x, dtype=np.float64), np.array(z, dtype=np.float64),
                              np.array(pitch, dtype=np.float64)])
        return ids, features, cp, np.array(clear, dtype=np.float64)

    def experiences(self) -> List[Experience]:
        """Return every stored experience, in insertion order."""
        return self.arrays().experiences()

    def export(self, path: str) -> int:
        """Write every experience to ``path`` (.npz or .csv, see module doc); return how many."""
        arr = self.arrays()
        write_arrays(path, arr, self._dimension or 0)
        return len(arr)

    def import_(self, path: str) -> int:
        """Add every experience of ``path`` (.npz or .csv) in one transaction; return how many."""
        return self.add_arrays(read_arrays(path))

    def close(self) -> None:
        """Close the database (every acknowledged write is already on disk)."""
        with self._lock:
            self._close_quietly()

    def __enter__(self) -> 'ExperienceStore':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class Integrity:
    """
    What :meth:`ExperienceStore.integrity` found.

    :param quick_check: SQLite's ``PRAGMA quick_check`` answer (``'ok'`` when sound).
    :param counter: experiences acknowledged: the larger of the counter table and the
        ``.acks`` file.
    :param rows: experiences present.
    :param successes: successful experiences present.
    :param table_counter: the counter table alone (None: not read); below ``counter`` when
        whole commits were lost with their counter updates (a damaged WAL).
    """

    quick_check: str
    counter: int
    rows: int
    successes: int
    table_counter: Optional[int] = None

    @property
    def sound(self) -> bool:
        """Return whether quick_check passed and the counter matches the rows."""
        return self.quick_check == 'ok' and self.counter == self.rows


def open_store(path: str, bounds: Optional[Bounds] = None, accept_loss: bool = False,
               create_directory: bool = False) -> Tuple[ExperienceStore, Integrity]:
    """
    Open a store to serve: refuse what the server cannot read, write or trust.

    Refused (StoreRefused, one line): everything :class:`ExperienceStore` refuses, a missing
    directory, a failed quick_check (a corrupt file), and an acknowledged count (the counter
    table or the ``.acks`` file, see :meth:`ExperienceStore.integrity`) that differs from the
    rows unless ``accept_loss`` (then both counts are set to the rows and the difference noted
    in the meta entry ``accepted_loss``; the returned Integrity still holds both numbers).

    :param path: the store file (``~`` expanded); created, empty, when missing.
    :param bounds: physical bounds for the experiences added through the store.
    :param accept_loss: serve a store whose rows differ from its counter.
    :param create_directory: create a missing directory instead of refusing it.
    """
    store = ExperienceStore(path, bounds, create_directory)
    try:
        found = store.integrity()
        if found.quick_check != 'ok':
            raise StoreRefused(f'{store.path}: corrupt (SQLite quick_check: '
                               f'{found.quick_check})')
        if found.counter != found.rows:
            if not accept_loss:
                hint = _wal_hint(found, store.acks_path)
                raise StoreRefused(
                    f'{store.path}: {found.counter} experiences were acknowledged, '
                    f'{found.rows} are stored ({_difference(found)}){hint}; refused '
                    '(accept_loss:=true serves the rows that remain)')
            store.accept_rows()
    except BaseException:
        store.close()
        raise
    return store, found


def _wal_hint(found: Integrity, acks_path: str) -> str:
    if found.table_counter is None or found.table_counter >= found.counter:
        return ''
    return (f'; the in-store counter ({found.table_counter}) lost them too, so whole commits '
            f'are missing (a damaged WAL); {os.path.basename(acks_path)} kept the count')


def _difference(found: Integrity) -> str:
    if found.counter > found.rows:
        return f'{found.counter - found.rows} lost'
    return f'{found.rows - found.counter} more than acknowledged'


def _columns(rows: List[Tuple], count: int) -> List[list]:
    """
    Return the ``count`` columns of fetched rows as lists.

    One list comprehension per column: ``zip(*rows)`` unpacks every row as an argument, about
    4x slower at 1M rows (0.78 s against 0.20 s on the benchmark machine).
    """
    return [[row[k] for row in rows] for k in range(count)]


def _rows_to_arrays(rows: List[Tuple], d: int) -> ExperienceArrays:
    n = len(rows)
    if n == 0:
        return ExperienceArrays.from_experiences([], d)
    cols = _columns(rows, 9)
    feats = np.frombuffer(b''.join(cols[1]), dtype='<f8').reshape(n, d).astype(np.float64)
    cp = np.column_stack([np.array(cols[2]), np.array(cols[3]), np.array(cols[4])])
    return ExperienceArrays(np.array(cols[0], dtype=str), feats, cp.astype(np.float64),
                            np.array(cols[5], dtype=bool), np.array(cols[6], dtype=np.float64),
                            np.array(cols[7], dtype=str), np.array(cols[8], dtype=np.float64))


_CSV_HEAD = ['object_id', 'source', 'success', 'min_clearance', 'cp_x', 'cp_z', 'cp_pitch',
             'created_at']


def write_arrays(path: str, arr: ExperienceArrays, dimension: int) -> None:
    """Write experiences to ``path`` in the exchange format its ending names (.npz, .csv)."""
    path = str(path)
    if path.endswith('.npz'):
        np.savez_compressed(path, format=np.array(NPZ_FORMAT), format_version=np.int64(1),
                            feature_dimension=np.int64(dimension), object_id=arr.object_id,
                            features=arr.features, cp=arr.cp, success=arr.success,
                            min_clearance=arr.min_clearance, source=arr.source,
                            created_at=arr.created_at)
    elif path.endswith('.csv'):
        with open(path, 'w', newline='', encoding='utf-8') as f:
            writer = csv.writer(f)
            writer.writerow(_CSV_HEAD + [f'f{k}' for k in range(dimension)])
            for i in range(len(arr)):
                writer.writerow([arr.object_id[i], arr.source[i], int(arr.success[i])]
                                + [repr(float(v)) for v in (arr.min_clearance[i], *arr.cp[i],
                                                            arr.created_at[i])]
                                + [repr(float(v)) for v in arr.features[i]])
    else:
        raise ValueError(f'{path}: expected a file name ending in .npz or .csv')


def read_arrays(path: str) -> ExperienceArrays:
    """Read an exchange file (.npz or .csv); raise ValueError when it is not one."""
    path = str(path)
    if path.endswith('.npz'):
        with np.load(path, allow_pickle=False) as z:
            if 'format' not in z or str(z['format']) != NPZ_FORMAT:
                raise ValueError(f'{path}: not a {NPZ_FORMAT} npz file')
            n = z['cp'].shape[0]
            d = int(z['feature_dimension'])
            return ExperienceArrays(z['object_id'].astype(str),
                                    z['features'].astype(np.float64).reshape(n, d),
                                    z['cp'].astype(np.float64).reshape(n, 3),
                                    z['success'].astype(bool),
                                    z['min_clearance'].astype(np.float64),
                                    z['source'].astype(str), z['created_at'].astype(np.float64))
    if path.endswith('.csv'):
        with open(path, newline='', encoding='utf-8') as f:
            reader = csv.reader(f)
            head = next(reader, None)
            if head is None or head[:len(_CSV_HEAD)] != _CSV_HEAD:
                raise ValueError(f'{path}: expected the header {",".join(_CSV_HEAD)},f0,...')
            d = len(head) - len(_CSV_HEAD)
            rows = list(reader)
        exps = [Experience(r[0], [float(v) for v in r[8:]], [float(r[4]), float(r[5]),
                                                             float(r[6])],
                           r[2] == '1', float(r[3]), r[1], float(r[7])) for r in rows]
        return ExperienceArrays.from_experiences(exps, d)
    raise ValueError(f'{path}: expected a file name ending in .npz or .csv')
