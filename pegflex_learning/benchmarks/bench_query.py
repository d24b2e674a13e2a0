# SPDX-License-Identifier: Apache-2.0
"""
Benchmark: in-process CompoundKDE.query CPU time, this tree against another commit's density.

Run from the workspace root after ``source install/setup.bash``::

    python pegflex_learning/benchmarks/bench_query.py [--ref main] [--sizes 10000,100000]
        [--cases sweep,lattice20,lattice200,jitter] [--queries 40] [--inserts N]

The density modules (density, mixture, mode_search, clusters) of ``--ref`` are exported with
``git show`` into a temporary package, so both versions run in one process on the same stores
(those of bench_learning.py) and the same queries, alternating query by query; the figure is
the median CPU time (``time.process_time``, less sensitive than wall time to a shared machine's
load) of one ``query``, after every density's ``warm``. It also prints the largest difference
between the two answers (box units, relative density). No DDS: bench_learning.py measures the
round trip.

With ``--inserts N`` it times online learning instead: N times, one new particle of an
existing object (its features, a cp near the store's centre, clearance 1 mm) is appended to both
densities (``CompoundKDE.extended``, as LiveDensity.snapshot does after an insert) and a query
between objects follows; the figure is the median CPU time of the extension plus that query.
"""

import argparse
import importlib
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')   # as density_server (server_entry)

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _export(ref: str, root: Path) -> object:
    """Return the density module of ``ref``, exported into a temporary package."""
    pkg = root / 'pegflex_learning_ref'
    pkg.mkdir()
    (pkg / '__init__.py').write_text('')
    for name in ('density', 'mixture', 'mode_search', 'clusters'):
        got = subprocess.run(['git', 'show', f'{ref}:pegflex_learning/pegflex_learning/'
                              f'{name}.py'], cwd=HERE, capture_output=True, text=True)
        if got.returncode and name == 'clusters':   # before the path by object (8739fb7)
            continue
        got.check_returncode()
        (pkg / f'{name}.py').write_text(got.stdout)
    sys.path.insert(0, str(root))
    return importlib.import_module('pegflex_learning_ref.density')


def main() -> int:
    """Print one row per store and query kind."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--ref', default='main')
    ap.add_argument('--sizes', default='10000,100000')
    ap.add_argument('--cases', default='sweep,lattice20,lattice200,jitter')
    ap.add_argument('--queries', type=int, default=40)
    ap.add_argument('--inserts', type=int, default=0, metavar='N',
                    help='time N inserts, each extending the density and followed by a query')
    args = ap.parse_args()
    bench = importlib.import_module('bench_learning')   # beside this file: stores, queries
    from pegflex_common.machine import cpu_model
    from pegflex_learning import density as this
    rev = subprocess.run(['git', 'rev-parse', '--short', args.ref], cwd=HERE, check=True,
                         capture_output=True, text=True).stdout.strip()
    head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=HERE, check=True,
                          capture_output=True, text=True).stdout.strip()
    load = os.getloadavg()
    what = (f'median CPU ms of an insert (the density extended by one particle) and the query '
            f'after it, over {args.inserts} inserts' if args.inserts else
            f'median CPU ms per query over {args.queries} queries')
    print(f'# {time.strftime("%Y-%m-%dT%H:%M:%S")}, CPU {cpu_model()} ({os.cpu_count()} CPUs),'
          f' load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; {args.ref} = {rev}, this tree '
          f'at {head}; {what}', flush=True)
    print('| particles | store | queries | ref [ms] | this [ms] | speed-up | max du | '
          'max rel density diff |')
    print('|---|---|---|---|---|---|---|---|', flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        ref = _export(args.ref, Path(tmp))
        for n in [int(v) for v in args.sizes.split(',') if v]:
            for case in args.cases.split(','):
                data = bench._data(n, case)
                kdes = {}
                for name, mod in (('ref', ref), ('this', this)):
                    config = mod.DensityConfig(sigma_p=0.05, sigma_o=bench.CASES[case][4])
                    kdes[name] = mod.CompoundKDE.from_particles(
                        data.object_id, data.features, data.cp, data.min_clearance, config)
                    kdes[name].warm()
                rng = np.random.default_rng(7)
                if args.inserts:
                    _inserts(args.inserts, bench, data, kdes, {'ref': ref, 'this': this}, n,
                             case, rng)
                    continue
                for kind in ('at', 'between'):
                    feats = bench._features(data, kind, args.queries + 3, rng)
                    for f0 in feats[:3]:
                        for kde in kdes.values():
                            kde.query(f0)
                    cpu, outs = {'ref': [], 'this': []}, []
                    for f0 in feats[3:]:
                        out = {}
                        for name, kde in kdes.items():
                            t0 = time.process_time()
                            out[name] = kde.query(f0)
                            cpu[name].append(time.process_time() - t0)
                        outs.append(out)
                    _row(n, case, kind, cpu, outs)
    return 0


def _row(n, case, kind, cpu, outs):
    """Print one table row: median CPU times and the largest answer differences."""
    du = max(float(np.abs(o['ref'].u - o['this'].u).max()) for o in outs)
    dd = max(abs(o['this'].density / o['ref'].density - 1.0) for o in outs)
    a, b = (float(np.median(cpu[k])) * 1e3 for k in ('ref', 'this'))
    print(f'| {n} | {case} | {kind} | {a:.2f} | {b:.2f} | {a / b:.2f}x | {du:.1e} | {dd:.1e} |',
          flush=True)


def _inserts(count, bench, data, kdes, mods, n, case, rng):
    """Print the row of ``count`` inserts, each extending both densities, then a query."""
    feats = bench._features(data, 'between', count + 3, rng)
    for f0 in feats[:3]:                # the caches an insert carries over, built
        for kde in kdes.values():
            kde.query(f0)
    _, obj = np.unique(np.asarray(data.object_id, dtype=str), return_inverse=True)
    cpu, outs = {'ref': [], 'this': []}, []
    for i in range(count):
        j = int(rng.integers(0, len(data)))
        cp = np.clip(data.cp[j] + rng.normal(0.0, 0.01, 3), -0.5, 1.5)[None]
        out = {}
        for name, kde in kdes.items():
            mod = mods[name]
            row = mod.Kernels.raw(kde.config.box.standardise(cp), data.features[j:j + 1],
                                  obj[j:j + 1], np.array([0.001]), kde.config)
            t0 = time.process_time()
            kdes[name] = mod.CompoundKDE.extended(kde, mod.Kernels.concat([kde.kernels, row]))
            out[name] = kdes[name].query(feats[3 + i])
            cpu[name].append(time.process_time() - t0)
        outs.append(out)
    _row(n, case, 'after an insert', cpu, outs)


if __name__ == '__main__':
    sys.exit(main())
