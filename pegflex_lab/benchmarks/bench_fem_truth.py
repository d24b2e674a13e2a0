# SPDX-License-Identifier: Apache-2.0
"""
Validate the 3-D FEM truth against the paper's Table 2 and measure its cost.

For the paper's silicone strips (40/60/80 x 15 x 2 mm, 1150 kg/m^3, grasp depth 6.8 mm at min_x)
print the FEM tip deflection at pitch 0 beside the measured means and the paper's own model, the
discretisation check (two refinements), the planner's figure (the model-form gap) and the cost of
one solve and of a full table. Nothing is tuned toward the measurements or the planner.
Usage: python bench_fem_truth.py [--nu 0.49] [--threads 2] [--no-table]
"""

import argparse
import dataclasses
import datetime
import os
import platform
import tempfile
import time

import numpy as np
from pegflex_lab.fem_truth import FemSettings, FemTruth

#: (length [mm], E [MPa], measured mean [mm] or None, paper's own model [mm]), Table 2.
TABLE_2 = ((40, 3.6, 2.25, 2.5), (60, 3.6, 10.25, 10.5), (80, 3.6, 29.25, 33.5),
           (80, 4.4, None, 28.3))
WIDTH, THICKNESS, DENSITY, GRASP = 0.015, 0.002, 1150.0, 0.0068


def strip(length: float):
    """Return (vertices, faces) of a closed box length x WIDTH x THICKNESS [m], centred."""
    import trimesh
    mesh = trimesh.creation.box(extents=(length, WIDTH, THICKNESS))
    return mesh.vertices, mesh.faces


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--nu', type=float, default=0.49)
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--no-table', action='store_true')
    parser.add_argument('--no-deflection', action='store_true')
    parser.add_argument('--pitches', type=int, default=15, help='table pitches in [-0.2, 0.9]')
    parser.add_argument('--load-factors', type=int, default=5, help='in [0.7, 1.35]')
    parser.add_argument('--offsets', type=float, nargs='+', default=[-0.002, 0.0, 0.002])
    args = parser.parse_args()
    base = FemSettings(threads=args.threads)
    fine = dataclasses.replace(base, maxh=1.5 * base.maxh, order=base.order + 1)
    print(f'bench_fem_truth {datetime.datetime.now().isoformat(timespec="seconds")} on '
          f'{platform.node()} ({os.cpu_count()} cpus), threads {args.threads}, nu {args.nu}')
    print(f'discretisation: order {base.order}, maxh {base.maxh * 1e3:.1f} mm; check: order '
          f'{fine.order}, maxh {fine.maxh * 1e3:.1f} mm; clamp lines {base.clamp_h * 1e3:.1f} mm')
    try:
        from pegflex_model.validate import deflection_mm
    except ImportError:
        deflection_mm = None
    head = (f'{"strip":>6} {"E MPa":>6} {"measured":>9} {"paper":>6} {"FEM":>7} {"FEM fine":>8} '
            f'{"err":>7} {"planner":>8} {"solve s":>8} {"dofs":>6}')
    print('maximum (tip) deflection at pitch 0 [mm]; err = FEM - measured')
    print(head)
    for length_mm, youngs, measured, paper in () if args.no_deflection else TABLE_2:
        mesh = strip(length_mm * 1e-3)
        truth = FemTruth(*mesh, DENSITY, youngs * 1e6, args.nu, GRASP, settings=base)
        start = time.perf_counter()
        fem = truth.tip_deflection() * 1e3
        seconds = time.perf_counter() - start
        fem_fine = FemTruth(*mesh, DENSITY, youngs * 1e6, args.nu, GRASP,
                            settings=fine).tip_deflection() * 1e3
        planner = deflection_mm(length_mm, youngs, 'auto') if deflection_mm else float('nan')
        m = '-' if measured is None else f'{measured:.2f}'
        err = '-' if measured is None else f'{fem - measured:+.2f}'
        print(f'{length_mm:>4}mm {youngs:>6.1f} {m:>9} {paper:>6.2f} {fem:>7.2f} '
              f'{fem_fine:>8.2f} {err:>7} {planner:>8.2f} {seconds:>8.1f} '
              f'{truth._fem["ndof"]:>6}')
    if not args.no_table:
        truth = FemTruth(*strip(0.08), DENSITY, 3.6e6, args.nu, GRASP, settings=base)
        grid = (np.linspace(-0.2, 0.9, args.pitches), np.linspace(0.7, 1.35, args.load_factors),
                args.offsets)
        with tempfile.TemporaryDirectory() as cache:
            start = time.perf_counter()
            table = truth.table(*grid, cache_dir=cache)
            seconds = time.perf_counter() - start
            start = time.perf_counter()
            truth.table(*grid, cache_dir=cache)
            cached = time.perf_counter() - start
        info = table.info
        print(f'table 80 mm strip, {len(grid[0])} pitches x {len(grid[1])} load factors x '
              f'{len(grid[2])} offsets: {seconds:.1f} s ({info["solves"]:.0f} states, '
              f'{info["iterations"]:.0f} Newton iterations, {info["ndof"]:.0f} dofs, '
              f'{seconds / info["solves"]:.1f} s per state), cached {cached * 1e3:.0f} ms')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
