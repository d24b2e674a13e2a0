# SPDX-License-Identifier: Apache-2.0
"""
The exhaustive control-point sweep of Table 1 (``sweep`` executable, ROS-free).

For each object: model it (pegflex_model), prepare the chain and P0/P1 (pegflex_executor's
trajectory core), judge every cp of a regular grid (default 20^3 = 8000 over the box
:data:`pegflex_sim.evaluate.CP_BOX`) with the fast or the pybullet collision path, store every
attempt in the pegflex_learning experience store, and report Table 1 (text, ``--json``) and a
Fig. 7 style plot (``--png``).

Work is cut into chunks of cps. Finished chunks are saved in a state directory (``--state``,
default ``<store>.sweep`` or ``.pegflex_sweep``), so an interrupted sweep run again with the same
arguments continues where it stopped; an object's experiences are written to the store once all
its chunks are done, and the store's metadata remembers that, so they are never written twice.
Chunks run on local processes (``--jobs``, default all cores) or on a Dask distributed cluster
(``--scheduler tcp://HOST:PORT``). On Dask every wait is bounded by ``--scheduler-timeout``
(:data:`DASK_TIMEOUT`, 10 s): a scheduler not reached within it, or a cluster left without a
single worker for that long while chunks are still to do (every worker died), ends the sweep
with :class:`DaskFailure` (one line, exit 1); the chunks finished until then are saved.
"""

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
import hashlib
import json
import os
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from pegflex_lab.report import markdown_report, plot_fig7, summary, table_text
from pegflex_sim.evaluate import (control_points, CP_BOX, evaluate_fast, evaluate_pybullet,
                                  prepare, PreparedObject, SweepSettings)

STATE_VERSION = 1
#: [s] default bound of a Dask wait: reaching the scheduler, or a cluster without workers
DASK_TIMEOUT = 10.0
#: [s] how often a Dask sweep checks that its cluster still has workers
DASK_POLL = 0.5


class DaskFailure(RuntimeError):
    """The Dask cluster cannot run the sweep (unreachable, no worker left); the message says."""


def evaluate_chunk(obj: PreparedObject, cps: np.ndarray, collision: str
                   ) -> Tuple[np.ndarray, np.ndarray]:
    """Judge one chunk of cps (runs in a worker process or on a Dask worker)."""
    if collision == 'pybullet':
        return evaluate_pybullet(obj, cps, _worker_world(obj.geometry))
    return evaluate_fast(obj, cps)


_WORLDS: Dict[Any, Any] = {}


def _worker_world(geometry: Any) -> Any:
    """Return this process's pybullet world for a geometry (created once per process)."""
    from pegflex_sim.world import World
    if geometry not in _WORLDS:
        _WORLDS[geometry] = World(geometry)
    return _WORLDS[geometry]


def _digest(*parts: Any) -> str:
    return hashlib.sha1(repr(parts).encode()).hexdigest()[:12]


def _safe(name: str) -> str:
    return ''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)


class Progress:
    """A one-line progress bar on stderr (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, total: int, stream: Any = None, enabled: bool = True,
                 name: str = 'sweep', unit: str = 'cps') -> None:
        self.total, self.done = max(1, int(total)), 0
        self.name, self.unit = name, unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.start = time.monotonic()
        self._last_decile = -1

    def advance(self, n: int, label: str = '') -> None:
        """Count ``n`` more control points done and redraw."""
        self.done += int(n)
        if not self.enabled:
            return
        frac = min(1.0, self.done / self.total)
        elapsed = time.monotonic() - self.start
        bar = '#' * int(30 * frac) + '.' * (30 - int(30 * frac))
        text = (f'{self.name} [{bar}] {self.done}/{self.total} {self.unit} {100 * frac:5.1f} % '
                f'{elapsed:6.1f} s {label}')
        if self.tty:
            self.stream.write('\r' + text)
            if self.done >= self.total:
                self.stream.write('\n')
        elif int(10 * frac) != self._last_decile:
            self._last_decile = int(10 * frac)
            self.stream.write(text + '\n')
        self.stream.flush()


class Unfinished(Exception):
    """A sweep stopped at its ``max_chunks`` limit; its chunks so far are saved (resumable)."""

    def __init__(self, done: int, remaining: int) -> None:
        super().__init__(f'{done} chunk(s) done, {remaining} left: run again to continue')
        self.done, self.remaining = done, remaining


def sweep(names: Sequence[str], grid: int = 20, collision: str = 'fast',
          store: Optional[str] = None, state: Optional[str] = None, jobs: int = 0,
          scheduler: Optional[str] = None, settings: SweepSettings = SweepSettings(),
          chunk: int = 500, geometry: Any = None, progress: bool = True,
          log: Callable[[str], None] = print,
          max_chunks: int = 0, task: Any = None,
          scheduler_timeout: float = DASK_TIMEOUT) -> Dict[str, Dict[str, Any]]:
    """
    Run the sweep; return ``{object_id: {'cps', 'success', 'clearance', 'summary'}}``.

    :param names: catalogue names, mesh files or folders of meshes.
    :param grid: cp points per axis.
    :param collision: 'fast' | 'pybullet'.
    :param store: experience store file (SQLite), or None for no store.
    :param state: resume directory (default ``<store>.sweep`` or ``.pegflex_sweep``).
    :param jobs: local worker processes (0 = all cores, 1 = in this process).
    :param scheduler: Dask scheduler address ``tcp://HOST:PORT`` (overrides ``jobs``).
    :param max_chunks: run at most this many of the chunks still to do (0 = all), e.g. to
        time-box a sweep on a shared machine; the rest is left for the next run.
    :param task: the task setting (:mod:`pegflex_lab.task`, a key or a setting: the hole and
        how P0 is chosen; default tip-levelled); recorded in the store as ``task``.
    :param scheduler_timeout: [s] bound of each Dask wait (see :data:`DASK_TIMEOUT`).
    :raises DaskFailure: the scheduler not reached, or no worker left, within the bound.
    :raises Unfinished: ``max_chunks`` left chunks to do (nothing is stored then).
    :raises pegflex_sim.objects.ObjectError: an unknown name or unreadable mesh.
    :raises ValueError: bad grid or collision path.
    """
    from pegflex_common.cell_geometry import load
    from pegflex_model.features import feature_vector
    from pegflex_sim import objects
    from pegflex_lab.task import task as task_setting
    task = task if hasattr(task, 'key') else task_setting(task)
    if collision not in ('fast', 'pybullet'):
        raise ValueError(f"collision must be 'fast' or 'pybullet', got {collision!r}")
    if int(grid) < 1:
        raise ValueError(f'grid must be >= 1, got {grid}')
    if store and os.path.exists(store):  # before the work: a store is for one setting
        from pegflex_learning.store import ExperienceStore
        with ExperienceStore(store, read_only=True) as existing:
            _same_task(store, existing.metadata(), task.key)
    geometry = task.geometry(geometry or load())
    cps = control_points(grid, CP_BOX)
    resolved = list(objects.iterate(list(names)))  # fail early on a bad name or file
    prepared: List[PreparedObject] = []
    for obj in resolved:
        deformation = objects.model(obj, 0.0, settings.model)
        start = task.start(float(deformation.section.free_length), geometry)
        prepared.append(prepare(obj.object_id, deformation.section, obj.material, geometry,
                                settings, features=feature_vector(deformation), start=start))
    state = state or ((store + '.sweep') if store else '.pegflex_sweep')
    os.makedirs(state, exist_ok=True)
    chunks = [(lo, min(lo + chunk, len(cps))) for lo in range(0, len(cps), chunk)]
    results: Dict[str, Dict[str, Any]] = {}
    todo = []
    for obj in prepared:
        key = _digest(STATE_VERSION, obj.object_id, grid, collision, settings, geometry,
                      CP_BOX, obj.start.tolist(), obj.end.tolist(), chunk)
        folder = os.path.join(state, f'{_safe(obj.object_id)}-{key}')
        os.makedirs(folder, exist_ok=True)
        results[obj.object_id] = {'key': key, 'folder': folder, 'obj': obj,
                                  'success': np.zeros(len(cps), dtype=bool),
                                  'clearance': np.zeros(len(cps)), 'cps': cps}
        for i, (lo, hi) in enumerate(chunks):
            path = os.path.join(folder, f'chunk_{i:05d}.npz')
            if os.path.exists(path):
                with np.load(path) as saved:
                    results[obj.object_id]['success'][lo:hi] = saved['success']
                    results[obj.object_id]['clearance'][lo:hi] = saved['clearance']
            else:
                todo.append((obj, i, lo, hi, path))
    bar = Progress(len(cps) * len(prepared), enabled=progress)
    bar.advance(len(cps) * len(prepared) - sum(hi - lo for _, _, lo, hi, _ in todo),
                'resumed' if todo else 'all chunks already done')
    if todo:
        log(f'sweep: {len(prepared)} object(s) x {len(cps)} cps, {len(todo)} chunk(s) to run '
            f'({collision} path, ' + (f'Dask {scheduler})' if scheduler else
                                      f'{jobs or os.cpu_count()} local process(es))'))
    left = todo[max_chunks:] if max_chunks > 0 else []
    _run(todo[:len(todo) - len(left)], collision, jobs, scheduler, results, bar,
         scheduler_timeout)
    if left:
        raise Unfinished(len(todo) - len(left), len(left))
    if store:
        _store(store, results, task.key)
    for name, r in results.items():
        obj = r['obj']
        r['summary'] = summary(r['success'], r['clearance'], grid=int(grid),
                               collision_path=collision, links=settings.links,
                               samples=settings.samples, beam_model=obj.beam_model,
                               cp_box=[list(b) for b in CP_BOX],
                               start=obj.start.tolist(), end=obj.end.tolist())
    return results


def _save(path: str, success: np.ndarray, clearance: np.ndarray) -> None:
    tmp = path + '.partial'  # not *.npz: an interrupted write is never taken for a chunk
    with open(tmp, 'wb') as f:
        np.savez(f, success=success, clearance=clearance)
    os.replace(tmp, path)


def _run_dask(todo: list, collision: str, scheduler: str, cps: np.ndarray,
              done: Callable[..., None], timeout: float) -> None:
    """Run the chunks on a Dask cluster; every wait bounded by ``timeout`` (DaskFailure)."""
    from distributed import Client, KilledWorker, wait
    from distributed.comm.core import CommClosedError
    try:
        client = Client(scheduler, timeout=f'{timeout}s')
    except (OSError, TimeoutError) as err:
        raise DaskFailure(f'cannot reach the Dask scheduler {scheduler} within {timeout:g} s '
                          f'({type(err).__name__}); is it running, and is the address '
                          'right?') from None
    with client:
        futures = {}
        for obj, _, lo, hi, path in todo:
            future = client.submit(evaluate_chunk, obj, cps[lo:hi], collision, pure=False)
            futures[future] = (obj, lo, hi, path)
        pending = set(futures)
        workerless_since: Optional[float] = None
        try:
            while pending:
                try:
                    finished, pending = wait(pending, timeout=DASK_POLL,
                                             return_when='FIRST_COMPLETED')
                except TimeoutError:
                    finished = set()
                for future in finished:
                    done(*futures[future], future.result())
                if not pending:
                    break
                if client.nthreads():
                    workerless_since = None
                elif workerless_since is None:
                    workerless_since = time.monotonic()
                elif time.monotonic() - workerless_since >= timeout:
                    raise DaskFailure(
                        f'no Dask worker left on {scheduler} for {timeout:g} s (did they all '
                        f'die?); {len(pending)} chunk(s) not done, the finished ones are '
                        'saved: run again to continue')
        except KilledWorker as err:
            raise DaskFailure(f'a chunk killed every Dask worker that ran it ({err}); the '
                              'finished chunks are saved') from None
        except (OSError, CommClosedError) as err:
            raise DaskFailure(f'lost the Dask scheduler {scheduler} ({type(err).__name__}); '
                              'the finished chunks are saved') from None


def _run(todo: list, collision: str, jobs: int, scheduler: Optional[str],
         results: Dict[str, Dict[str, Any]], bar: Progress,
         scheduler_timeout: float = DASK_TIMEOUT) -> None:
    def done(obj: PreparedObject, lo: int, hi: int, path: str, value: tuple) -> None:
        success, clearance = value
        results[obj.object_id]['success'][lo:hi] = success
        results[obj.object_id]['clearance'][lo:hi] = clearance
        _save(path, success, clearance)
        bar.advance(hi - lo, obj.object_id)

    if not todo:
        return
    cps = next(iter(results.values()))['cps']
    if scheduler:
        _run_dask(todo, collision, scheduler, cps, done, scheduler_timeout)
        return
    workers = jobs or os.cpu_count() or 1
    if workers == 1 or len(todo) == 1:
        for obj, _, lo, hi, path in todo:
            done(obj, lo, hi, path, evaluate_chunk(obj, cps[lo:hi], collision))
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(evaluate_chunk, obj, cps[lo:hi], collision): (obj, lo, hi, path)
                   for obj, _, lo, hi, path in todo}
        for future in as_completed(futures):
            done(*futures[future], future.result())


def _same_task(path: str, meta: Dict[str, str], task: str) -> None:
    if meta.get('task', task) != task:
        raise ValueError(f'store {path!r} holds experiences of task setting '
                         f'{meta["task"]!r}, not {task!r}: use another store')


def _store(path: str, results: Dict[str, Dict[str, Any]], task: str) -> None:
    from pegflex_learning.store import ExperienceArrays, ExperienceStore
    store = ExperienceStore(path)
    try:
        meta = store.metadata()
        _same_task(path, meta, task)
        store.set_metadata('task', task)
        for name, r in results.items():
            tag = f'pegflex_lab.sweep:{name}:{r["key"]}'
            if meta.get(tag) == 'stored':
                continue
            n = len(r['cps'])
            features = np.tile(r['obj'].features, (n, 1))
            store.add_arrays(ExperienceArrays(
                np.full(n, name), features, r['cps'], r['success'], r['clearance'],
                np.full(n, 'sim'), np.zeros(n)))
            store.set_metadata(tag, 'stored')
    finally:
        store.close()


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``sweep``."""
    from pegflex_lab.task import DEFAULT_TASK, TASKS
    parser = argparse.ArgumentParser(
        prog='sweep', description='Exhaustive control-point sweep (paper Table 1): success and '
        'minimal clearance per cp, experiences into the pegflex_learning store.')
    parser.add_argument('--objects', nargs='+', required=True, metavar='NAME_OR_MESH',
                        help='catalogue names (strip_40, strip_60, strip_80, ...), mesh files '
                        '(STL, OBJ, PLY) or folders of meshes')
    parser.add_argument('--grid', type=int, default=20, help='cp points per axis (default 20)')
    parser.add_argument('--collision', choices=('fast', 'pybullet'), default='fast',
                        help='collision path: vectorised numpy (fast) or pybullet (reference)')
    parser.add_argument('--store', help='experience store (SQLite) to add every attempt to')
    parser.add_argument('--json', help='write the Table 1 counts per object as JSON here')
    parser.add_argument('--png', help='write the Fig. 7 style plot of successful cps here')
    parser.add_argument('--markdown', help='write Table 1 beside the paper as Markdown here')
    parser.add_argument('--state', help='resume directory (default <store>.sweep or '
                        '.pegflex_sweep)')
    parser.add_argument('--jobs', type=int, default=0, help='local processes (0 = all cores)')
    parser.add_argument('--scheduler', help='Dask distributed scheduler, tcp://HOST:PORT')
    parser.add_argument('--scheduler-timeout', type=float, default=DASK_TIMEOUT, metavar='S',
                        help='[s] give up when the scheduler is not reached, or the cluster '
                        f'has no worker, for this long (default {DASK_TIMEOUT:g})')
    parser.add_argument('--links', type=int, default=SweepSettings.links,
                        help='revolute joints of the object chain')
    parser.add_argument('--samples', type=int, default=SweepSettings.samples,
                        help='poses judged per trajectory')
    parser.add_argument('--chunk', type=int, default=500, help='cps per work unit')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--task', default=None, metavar='KEY',
                        help=f'task setting (pegflex_lab.task: {", ".join(TASKS)}; default '
                        f'{DEFAULT_TASK})')
    parser.add_argument('--max-chunks', type=int, default=0, metavar='N',
                        help='run at most N of the chunks still to do, then stop (resumable; '
                        'the table and the store are written by the run that finishes)')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``sweep`` (exit 0 on success, 1 when Dask cannot run it, 2 on bad arguments)."""
    from pegflex_sim.objects import ObjectError
    args = build_parser().parse_args(argv)
    if args.grid < 1 or args.links < 1 or args.samples < 2 or args.chunk < 1 or \
            args.max_chunks < 0 or not args.scheduler_timeout > 0:
        print('sweep: --grid, --links, --chunk must be >= 1, --samples >= 2, '
              '--max-chunks >= 0 and --scheduler-timeout > 0',
              file=sys.stderr)
        return 2
    if args.scheduler and not args.scheduler.startswith('tcp://'):
        print(f'sweep: --scheduler must look like tcp://HOST:PORT, got {args.scheduler!r}',
              file=sys.stderr)
        return 2
    settings = SweepSettings(links=args.links, samples=args.samples)
    start = time.monotonic()
    try:
        results = sweep(args.objects, args.grid, args.collision, args.store, args.state,
                        args.jobs, args.scheduler, settings, args.chunk,
                        progress=not args.no_progress, max_chunks=args.max_chunks,
                        task=args.task, scheduler_timeout=args.scheduler_timeout)
    except Unfinished as stopped:
        print(f'sweep: stopped at --max-chunks: {stopped}')
        return 0
    except DaskFailure as failed:
        print(f'sweep: {failed}', file=sys.stderr)
        return 1
    except (ObjectError, ValueError) as exc:
        print(f'sweep: {exc}', file=sys.stderr)
        return 2
    elapsed = time.monotonic() - start
    table = {name: r['summary'] for name, r in results.items()}
    print(table_text(table, paper=True))
    print(f'{len(table)} object(s), {args.grid}^3 = {args.grid ** 3} cps each, '
          f'{args.collision} path, {elapsed:.2f} s')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(table, f, indent=2)
    if args.markdown:
        with open(args.markdown, 'w') as f:
            f.write(markdown_report(table, argv if argv is not None else sys.argv[1:],
                                    elapsed))
    if args.png:
        plot_fig7(args.png, {n: r['cps'] for n, r in results.items()},
                  {n: r['success'] for n, r in results.items()},
                  {n: r['clearance'] for n, r in results.items()},
                  f'successful control points ({args.grid}^3 grid, {args.collision} path)')
    if args.store:
        print(f'experiences in {args.store}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
