# SPDX-License-Identifier: Apache-2.0
"""
Validate the 3-D FEM truth against the paper's Table 2 and measure its cost, old solver and new.

For the paper's silicone strips (40/60/80 x 15 x 2 mm, 1150 kg/m^3, grasp depth 6.8 mm at min_x)
print the FEM tip deflection at pitch 0 beside the measured means and the paper's own model, the
discretisation check (two refinements), the planner's figure (the model-form gap) and the cost of
one solve. Then, per object, the cost of the study's table (its pitches, load factors and grasp
offsets, the object held as the stand-in holds it) by version 1's solver (``reference``: Newton
with an energy line search, every offset ramped from zero) and by the fast one, and the largest
differences between the two tables' tip deflections and tip angles. Nothing is tuned toward the
measurements or the planner; no timing is asserted.
Usage: python bench_fem_truth.py [--nu 0.49] [--threads 1] [--fem medium] [--objects ...]
       [--no-deflection] [--no-table] [--no-reference] [--write docs/benchmarks/fem_truth.md]
"""

import argparse
import dataclasses
import datetime
import os
import platform
import tempfile
import time

import numpy as np
from pegflex_lab.evaluation import FEM_PRESETS
from pegflex_lab.fem_truth import FemSettings, FemTruth
from pegflex_model.constants import DEFAULT_GRASP_DEPTH as GRASP
from pegflex_model.validate import DENSITY, TABLE_2, THICKNESS, WIDTH

#: The paper's strips and two varying sections (catalogue names).
OBJECTS = ('strip_40', 'strip_60', 'strip_80', 'strip_80_tapered', 'strip_80_holed')


def strip(length: float):
    """Return (vertices, faces) of a closed box length x WIDTH x THICKNESS [m], centred."""
    import trimesh
    mesh = trimesh.creation.box(extents=(length, WIDTH, THICKNESS))
    return mesh.vertices, mesh.faces


def study_case(name: str, settings: FemSettings):
    """
    Return (FemTruth, (pitches, load factors, offsets)) of a catalogue object's table.

    As ``pegflex_lab.standin`` builds the independent truth: the mesh placed as the cell holds
    it, the pitches over the reach of the object's curves.
    """
    from pegflex_common.cell_geometry import load
    from pegflex_model.geometry import analyse_mesh
    from pegflex_sim.objects import resolve
    from pegflex_lab.standin import (FEM_LOAD_FACTORS, FEM_OFFSETS, FEM_PITCH_MARGIN,
                                     FEM_PITCH_POINTS, FEM_PITCH_WIDEN, solid, StandIn)
    obj = resolve(name)
    m = obj.material
    reach = StandIn(obj, load(), truth='model').nominal.pitches
    lo, hi = float(np.min(reach)), float(np.max(reach))
    widen = FEM_PITCH_WIDEN * (hi - lo) + FEM_PITCH_MARGIN
    pitches = np.round(np.linspace(lo - widen, hi + widen, FEM_PITCH_POINTS), 6)
    geometry = analyse_mesh(obj.vertices, obj.faces, obj.grasp_depth)
    local = (np.asarray(obj.vertices) - geometry.origin) @ geometry.rotation.T
    local[:, 0] += geometry.grasp_depth
    local, faces = solid(local, obj.faces)
    truth = FemTruth(local, faces, m.density, m.youngs_modulus, m.poisson_ratio,
                     obj.grasp_depth, 'min_x', settings)
    return truth, (pitches, FEM_LOAD_FACTORS, FEM_OFFSETS)


def timed_table(truth: FemTruth, grid, cache: str = '') -> tuple:
    """Return (table, cpu seconds, wall seconds) of a table computed (into ``cache``)."""
    cpu, wall = time.process_time(), time.perf_counter()
    table = truth.table(*grid, cache_dir=cache)
    return table, time.process_time() - cpu, time.perf_counter() - wall


def tips(table) -> tuple:
    """Return the tip deflection [m] (> 0 sagging) and tip angle [deg] of every state."""
    x, z = table.x, table.z
    return -z[..., -1], np.degrees(np.arctan2(z[..., -1] - z[..., -2], x[..., -1] - x[..., -2]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--nu', type=float, default=0.49)
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--fem', choices=sorted(FEM_PRESETS), default='medium',
                        help="the tables' discretisation (the study's --fem)")
    parser.add_argument('--objects', nargs='+', default=list(OBJECTS))
    parser.add_argument('--no-table', action='store_true')
    parser.add_argument('--no-deflection', action='store_true')
    parser.add_argument('--no-reference', action='store_true',
                        help="skip version 1's solver (the slow half of the table part)")
    parser.add_argument('--write', metavar='PAGE', help='also write the output as a Markdown '
                        'page with its command and commit (docs/benchmarks/fem_truth.md)')
    args = parser.parse_args()
    from pegflex_common.machine import run_to_page
    return run_to_page(lambda: run(args), args.write,
                       'The FEM truth: Table 2 and its cost (bench_fem_truth.py)', __file__)


def run(args) -> int:
    """Print the figures (main's options)."""
    base = FemSettings(threads=args.threads)
    fine = dataclasses.replace(base, maxh=1.5 * base.maxh, order=base.order + 1)
    print(f'bench_fem_truth {datetime.datetime.now().isoformat(timespec="seconds")} on '
          f'{platform.node()} ({os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}), threads '
          f'{args.threads}, nu {args.nu}')
    print(f'discretisation: order {base.order}, maxh {base.maxh * 1e3:.1f} mm; check: order '
          f'{fine.order}, maxh {fine.maxh * 1e3:.1f} mm; clamp lines {base.clamp_h * 1e3:.1f} mm')
    try:
        from pegflex_model.validate import deflection_mm
    except ImportError:
        deflection_mm = None
    head = (f'{"strip":>6} {"E MPa":>6} {"measured":>9} {"paper":>6} {"FEM":>7} {"FEM fine":>8} '
            f'{"err":>7} {"planner":>8} {"solve s":>8} {"dofs":>6}')
    if not args.no_deflection:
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
    if args.no_table:
        return 0
    preset = FEM_PRESETS[args.fem]
    settings = FemSettings(threads=args.threads, **preset)
    print(f'table per object, --fem {args.fem} ({preset}); seconds of CPU (wall); old = '
          "version 1's solver (FemSettings(reference=True)), new = the default; deviations of "
          'new from old over all states: tip deflection relative, tip angle [deg]')
    print(f'{"object":>17} {"states":>6} {"dofs":>6} {"old s":>14} {"its":>5} '
          f'{"new s":>13} {"its":>4} {"fact":>4} {"speed-up":>8} {"d drop":>8} {"d angle":>8}')
    totals, worst = [0.0, 0.0], [0.0, 0.0]
    cache = tempfile.TemporaryDirectory()
    for name in args.objects:
        truth, grid = study_case(name, settings)
        new, cpu, wall = timed_table(truth, grid, cache.name)
        info, states = new.info, new.x.shape[0] * new.x.shape[1] * new.x.shape[2]
        line = f'{name:>17} {states:>6} {info["ndof"]:>6.0f} '
        if args.no_reference:
            line += f'{"-":>14} {"-":>5} '
        else:
            old_truth, _, _ = study_case(name, dataclasses.replace(settings, reference=True))
            old, old_cpu, old_wall = timed_table(old_truth, grid)
            line += f'{old_cpu:>6.1f} ({old_wall:>5.1f}) {old.info["iterations"]:>5.0f} '
        line += f'{cpu:>5.1f} ({wall:>5.1f}) {info["iterations"]:>4.0f} ' \
                f'{info["factorisations"]:>4.0f} '
        if not args.no_reference:
            (d_new, a_new), (d_old, a_old) = tips(new), tips(old)
            drop = float(np.max(np.abs(d_new - d_old) / np.abs(d_old)))
            angle = float(np.max(np.abs(a_new - a_old)))
            totals = [totals[0] + old_cpu, totals[1] + cpu]
            worst = [max(worst[0], drop), max(worst[1], angle)]
            line += f'{old_cpu / cpu:>7.1f}x {drop:>8.1e} {angle:>8.1e}'
        print(line)
    if not args.no_reference and totals[1] > 0:
        print(f'all: old {totals[0]:.1f} s, new {totals[1]:.1f} s of CPU, '
              f'{totals[0] / totals[1]:.1f}x; largest deviations: tip deflection '
              f'{worst[0]:.1e} relative, tip angle {worst[1]:.1e} deg')
    start = time.perf_counter()  # the last object's table again, now from the cache
    truth.table(*grid, cache_dir=cache.name)
    print(f'cached table read in {(time.perf_counter() - start) * 1e3:.0f} ms')
    cache.cleanup()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
