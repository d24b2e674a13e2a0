# SPDX-License-Identifier: Apache-2.0
"""
Benchmark the sweep's two collision paths on the Table 1 workload (3 strips x 20^3 cps).

Run from the workspace root after ``source install/setup.bash``::

    python pegflex_lab/benchmarks/bench_sim.py --write docs/benchmarks/sim.md

The fast path runs the whole workload (in this process, then on all local cores as the
``sweep`` executable does, then the ``sweep`` executable itself from a cold start). The pybullet
path runs a random sample of cps per object (``--sample``) in one process; its time for the
whole workload is extrapolated from the per-cp cost, on one core and on all cores. The
agreement of both paths on that sample is reported too.
"""

import argparse
import datetime
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_lab.paper_report import machine
from pegflex_lab.sweep import sweep
from pegflex_model.features import feature_vector
from pegflex_sim import objects
from pegflex_sim.evaluate import (control_points, CP_BOX, evaluate_fast, evaluate_pybullet,
                                  prepare, SweepSettings)

STRIPS = ('strip_80', 'strip_60', 'strip_40')


def main() -> int:
    """Run the benchmark; print the figures and optionally write them as Markdown."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--grid', type=int, default=20)
    parser.add_argument('--sample', type=int, default=200, help='pybullet cps per object')
    parser.add_argument('--write', help='Markdown file for the figures')
    args = parser.parse_args()
    g = load()
    settings = SweepSettings()
    cps = control_points(args.grid)
    t = time.perf_counter()
    prepared = []
    for name in STRIPS:
        obj = objects.resolve(name)
        d = objects.model(obj)
        prepared.append(prepare(name, d.section, obj.material, g, settings,
                                features=feature_vector(d)))
    t_prepare = time.perf_counter() - t
    t = time.perf_counter()
    for obj in prepared:
        evaluate_fast(obj, cps)
    t_fast_1 = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        sweep(list(STRIPS), args.grid, 'fast', state=os.path.join(tmp, 's'), progress=False,
              log=lambda s: None)
        t_fast_n = time.perf_counter() - t
        t = time.perf_counter()
        run = subprocess.run([sys.executable, '-m', 'pegflex_lab.sweep',
                              '--objects', *STRIPS, '--grid', str(args.grid), '--state',
                              os.path.join(tmp, 'cold'), '--store',
                              os.path.join(tmp, 'exp.db'), '--no-progress'],
                             capture_output=True, text=True)
        t_cold = time.perf_counter() - t
        assert run.returncode == 0, run.stderr
    rng = np.random.default_rng(0)
    t_pb, agree, worst, n_pb = 0.0, 0, 0.0, 0
    for obj in prepared:
        sample = np.column_stack([rng.uniform(lo, hi, args.sample) for lo, hi in CP_BOX])
        f_ok, f_c = evaluate_fast(obj, sample)
        t = time.perf_counter()
        p_ok, p_c = evaluate_pybullet(obj, sample)
        t_pb += time.perf_counter() - t
        agree += int(np.sum(f_ok == p_ok))
        both = f_ok & p_ok
        worst = max(worst, float(np.max(np.abs(f_c[both] - p_c[both]))) if both.any() else 0.0)
        n_pb += len(sample)
    total = len(cps) * len(STRIPS)
    per_cp_pb = t_pb / n_pb
    t_pb_1 = per_cp_pb * total
    cores = os.cpu_count() or 1
    rows = [
        ('workload', f'{len(STRIPS)} strips x {args.grid}^3 = {total} control points, '
                     f'{settings.samples} poses each, {settings.links} links'),
        ('prepare 3 objects (model, P0/P1, pitch table)', f'{t_prepare:.2f} s'),
        ('fast path, 1 process', f'{t_fast_1:.2f} s ({1e6 * t_fast_1 / total:.0f} us per cp)'),
        (f'fast path, sweep() on {cores} local processes (incl. prepare)', f'{t_fast_n:.2f} s'),
        ('`sweep` command, cold start (imports, store, 3 x 8000)', f'{t_cold:.2f} s'),
        ('pybullet path, per cp (1 process)', f'{1e3 * per_cp_pb:.2f} ms ({n_pb} cps sampled)'),
        ('pybullet path, whole workload (extrapolated)',
         f'{t_pb_1:.0f} s on 1 core, {t_pb_1 / cores:.0f} s on {cores} cores'),
        ('speed-up fast vs pybullet (1 process each)', f'{t_pb_1 / t_fast_1:.0f}x'),
        ('agreement on the pybullet sample',
         f'{agree}/{n_pb} classifications, clearance within {worst * 1e3:.4f} mm'),
    ]
    for key, value in rows:
        print(f'{key:<62} {value}')
    if args.write:
        os.makedirs(os.path.dirname(os.path.abspath(args.write)), exist_ok=True)
        with open(args.write, 'w') as f:
            f.write('# pegflex_lab benchmark: fast vs pybullet collision path\n\n')
            f.write(f'Date: {datetime.datetime.now().isoformat(timespec="seconds")}  \n')
            f.write(f'Machine: {machine()}  \n')
            f.write('Command (workspace root, after `source install/setup.bash`): '
                    '`python pegflex_lab/benchmarks/bench_sim.py --write '
                    'docs/benchmarks/sim.md`\n\n| figure | value |\n|---|---|\n')
            for key, value in rows:
                f.write(f'| {key} | {value} |\n')
            f.write('\nGoal of issue #6: the Table 1 workload in at most 10 s on this 2-core '
                    'machine and at least 20x faster than the pybullet path.\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
