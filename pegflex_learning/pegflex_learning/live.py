# SPDX-License-Identifier: Apache-2.0
"""
The density a server keeps up to date while experiences arrive (ROS-free, thread-safe).

Three locks, so that neither side waits for the other's slow part. Writers
(:meth:`LiveDensity.record`) are serialised by the commit lock: the experience is committed
to the store first (concurrent writers in one group commit, one fsync for all), then appended
to growable particle buffers under the state lock, which is only ever held for a few
assignments. Readers take :meth:`snapshot`, an immutable
:class:`~pegflex_learning.density.CompoundKDE` over views of the buffers' filled prefix
(appends never touch that prefix), so queries run concurrently with inserts and never see a
half-written particle. A snapshot is built under the build lock (one builder at a time; a
reader arriving meanwhile waits for it, a writer does not) from what the state lock saw when
:meth:`snapshot` was called, so a query never waits for a commit's fsync and an insert never
waits for a snapshot's build, and every particle committed before :meth:`snapshot` is called
is in it. The first snapshot after an insert is built by
:meth:`~pegflex_learning.density.CompoundKDE.extended` from the previous one (raw particles), so
the feature groups, the k-d tree and the modes and start grids of the groups the insert left
alone carry over. With ``sparse_target > 0`` the snapshot is the compressed density of the
particles up to the last :meth:`recompress` plus the newer particles raw (built anew each
time); the server recompresses in the background when the raw tail grows.
"""

import threading
from typing import Dict, List, Optional

import numpy as np

from .density import CompoundKDE, DensityConfig, Kernels
from .sparse import compress
from .store import Experience, ExperienceArrays, ExperienceStore


class _Ticket:
    """One experience waiting for a group commit, and its answer."""

    __slots__ = ('exp', 'done', 'error', 'particles')

    def __init__(self, exp: Experience) -> None:
        self.exp = exp
        self.done = False
        self.error: Optional[BaseException] = None
        self.particles = 0


class LiveDensity:
    """
    Store plus density for one server.

    :param store: the experience store (owned by the caller).
    :param config: bandwidths, weighting, search box.
    :param sparse_target: kernels of the sparse density (0: no compression).
    """

    def __init__(self, store: ExperienceStore, config: DensityConfig,
                 sparse_target: int = 0) -> None:
        self.store = store
        self.config = config
        self.sparse_target = int(sparse_target)
        self._commit_lock = threading.Lock()   # writers: one group commit at a time
        self._state = threading.Lock()         # buffers, counts, the current snapshot: brief
        self._build = threading.Lock()         # one snapshot builder at a time
        self._queue_lock = threading.Lock()
        self._queue: List[_Ticket] = []
        self._objects: Dict[str, int] = {}
        self._n = 0
        d = store.feature_dimension or 0
        self._u = np.zeros((0, 3))
        self._f = np.zeros((0, d))
        self._obj = np.zeros(0, dtype=np.int64)
        self._c = np.zeros(0)
        self._compressed: Optional[Kernels] = None
        self._compressed_upto = 0
        self._snapshot: Optional[CompoundKDE] = None
        self._snapshot_n = -1                  # the particles of the newest built snapshot
        self._newest: Optional[CompoundKDE] = None
        self._previous: Optional[CompoundKDE] = None   # the last raw snapshot, to extend
        self.experiences = store.count()
        self._append_columns(*store.particles())

    # -- writers --------------------------------------------------------------------------

    def _append_arrays(self, arr: ExperienceArrays) -> None:
        self._append_columns([str(o) for o in arr.object_id], arr.features, arr.cp,
                             arr.min_clearance)

    def _append_columns(self, object_id: List[str], features: np.ndarray, cp: np.ndarray,
                        clearance: np.ndarray) -> None:
        n = len(object_id)
        if n == 0:
            return
        objects = self._objects
        obj = np.array([objects.setdefault(o, len(objects)) for o in object_id],
                       dtype=np.int64)
        u = self.config.box.standardise(cp)
        with self._state:       # readers see the count only after the rows are written
            self._reserve(self._n + n, features.shape[1])
            s = slice(self._n, self._n + n)
            self._u[s] = u
            self._f[s] = features
            self._obj[s] = obj
            self._c[s] = clearance
            self._n += n
            self._snapshot = None

    def _reserve(self, n: int, d: int) -> None:
        if self._f.shape[1] != d:
            if self._n:
                raise ValueError(f'features have dimension {d}, the density holds '
                                 f'{self._f.shape[1]}')
            self._f = np.zeros((0, d))
        cap = self._u.shape[0]
        if n <= cap:
            return
        cap = max(n, 2 * cap, 1024)
        # new buffers: snapshots keep views of the old ones, which are never written again
        for name, shape in (('_u', (cap, 3)), ('_f', (cap, d)), ('_obj', (cap,)), ('_c', (cap,))):
            old = getattr(self, name)
            new = np.zeros(shape, dtype=old.dtype)
            new[:self._n] = old[:self._n]
            setattr(self, name, new)

    def record(self, exp: Experience) -> int:
        """
        Commit ``exp`` to the store, then (if successful) add it; return the particles after it.

        Group commit: calls that arrive while another call commits wait for it, then the first
        of them commits every waiting experience in one transaction (one WAL fsync and one
        ``.acks`` append for all), so concurrent inserters are not limited to one fsync each.
        Each call returns only after its own experience is committed (durable before the
        answer, as before) and appended, and reports the particle count right after its own
        experience. When the batch is refused as invalid (ValueError, e.g. two first
        experiences of different dimension), its experiences are committed one by one, so
        each call gets its own answer; a storage error fails the whole batch (none committed).
        """
        ticket = _Ticket(exp)
        with self._queue_lock:
            self._queue.append(ticket)
        with self._commit_lock:
            if not ticket.done:
                with self._queue_lock:
                    batch, self._queue = self._queue, []
                self._commit(batch)
        if ticket.error is not None:
            raise ticket.error
        return ticket.particles

    def _commit(self, batch: List['_Ticket']) -> None:
        """Commit a batch (commit lock held) and set every ticket's answer."""
        try:
            try:
                self.store.add_many([t.exp for t in batch])
                groups = [batch]
            except ValueError:
                if len(batch) == 1:
                    raise
                groups = []
                for t in batch:              # one by one: each gets its own answer
                    try:
                        self.store.add(t.exp)
                        groups.append([t])
                    except Exception as e:  # noqa: B902 - this one is not committed
                        t.error, t.done = e, True
        except BaseException as e:  # noqa: B902 - the callers see the error and nothing commits
            for t in batch:
                t.error, t.done = e, True
            return
        for group in groups:
            self.experiences += len(group)
            ok = [t.exp for t in group if t.exp.success]
            if ok:
                self._append_arrays(ExperienceArrays.from_experiences(ok))
            n = self._n - len(ok)
            for t in group:
                n += int(t.exp.success)
                t.particles, t.done = n, True

    def recompress(self) -> bool:
        """Compress every particle so far into the sparse density (no-op without sparse)."""
        if self.sparse_target <= 0:
            return False
        with self._state:
            n = self._n
            raw = self._raw(0, n)
        if n == 0:
            return False
        kernels = compress(CompoundKDE(raw, self.config), self.sparse_target).kernels
        with self._state:
            if n > self._compressed_upto:
                self._compressed, self._compressed_upto = kernels, n
                self._snapshot, self._snapshot_n = None, -1   # the next reader builds anew
        return True

    def needs_recompress(self) -> bool:
        """Return whether the raw tail outgrew a tenth of the target (sparse on)."""
        if self.sparse_target <= 0:
            return False
        return self._n - self._compressed_upto > max(64, self.sparse_target // 10)

    # -- readers --------------------------------------------------------------------------

    def _raw(self, start: int, stop: int) -> Kernels:
        m = stop - start
        return Kernels(self._u[start:stop], self._f[start:stop],
                       np.full(m, self.config.sigma_p), np.full(m, self.config.sigma_o),
                       self._obj[start:stop], np.ones(m), self._c[start:stop])

    def snapshot(self) -> CompoundKDE:
        """
        Return the current density (immutable; safe to query from any thread).

        It holds every particle appended before the call; built (outside the state lock, so
        inserts go on meanwhile) only when an insert or a recompression made the last one
        stale.
        """
        with self._state:
            if self._snapshot is not None:
                return self._snapshot
            n = self._n
        with self._build:
            with self._state:
                if self._snapshot_n >= n:           # another reader built it meanwhile
                    return self._snapshot if self._snapshot is not None else self._newest
                n = self._n
                compressed, upto = self._compressed, self._compressed_upto
                previous = self._previous
                tail = self._raw(upto if compressed is not None else 0, n)
            if compressed is not None:
                snap = CompoundKDE(Kernels.concat([compressed, tail]), self.config)
            elif previous is not None:
                snap = previous.extended(tail)   # extends each previous once (build lock)
            else:
                snap = CompoundKDE(tail, self.config)
            with self._state:
                if self._compressed is compressed:  # else recompressed meanwhile: build anew
                    self._newest, self._snapshot_n = snap, n
                    self._previous = None if compressed is not None else snap
                    if self._n == n:
                        self._snapshot = snap       # still current: later readers reuse it
            return snap

    @property
    def current(self) -> bool:
        """Return whether :meth:`snapshot` would answer without building (no insert since)."""
        return self._snapshot is not None

    @property
    def particles(self) -> int:
        """Return the successful experiences in the density."""
        return self._n

    @property
    def objects(self) -> int:
        """Return the distinct objects among all stored experiences."""
        return len(self.store.objects())

    @property
    def feature_dimension(self) -> int:
        """Return the store's feature dimension (0 while none)."""
        return self.store.feature_dimension or 0
