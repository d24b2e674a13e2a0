# SPDX-License-Identifier: Apache-2.0
"""
Where a noisy scan's sag error comes from: its sections with the clean mesh's put back.

For each object (bench_scans.py's: the paper's strips and the shipped meshes) and noise draw
(its ``noise`` condition: the dense mesh, isotropic Gaussian vertex noise sigma, seeds 0..N-1),
the robust sections (area A(s), inertia I(s), free length) are modelled as they are, then with
the clean mesh's I interpolated at their stations, with its A, and with both (the free length
and the stations stay the scan's). The sag goes as q / EI with q = rho g A, so the rows say
which estimate carries the error: a row's sd well below the method's names the culprit. A and I
share the robust thickness h (A = b h, I ~ b h^3), so their errors partly cancel (the sag goes
as 1 / h^2): putting back one of them alone can raise the sd. Prints per object the sd, mean
and largest |error| [%] of each row against the clean mesh's sag. A diagnostic, not a method;
run (workspace root, after `source install/setup.bash`):
python pegflex_model/benchmarks/decompose_scans.py [--sigma 0.0005] [--seeds 60]
[--objects notched_60] [--write docs/benchmarks/scans_decomposed.md]
"""

import argparse
import dataclasses
import datetime
import os
import platform
import sys

import numpy as np

from pegflex_common.machine import cpu_model, run_to_page
from pegflex_model.catalogue import CATALOGUE
from pegflex_model.constants import DEFAULT_GRASP_DEPTH
from pegflex_model.geometry import analyse_mesh
from pegflex_model.pipeline import deform
from pegflex_model.scans import dense, noisy, outer_surface

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
ROWS = ('method', 'clean I', 'clean A', 'clean A and I')


def decompose(clean, sigma: float, seeds: int) -> np.ndarray:
    """Return (seeds, 4) sag errors [%]: the method, then with clean I, A, A and I."""
    material = CATALOGUE['strip_60'].material      # bench_scans.py's silicone
    truth = analyse_mesh(*clean, DEFAULT_GRASP_DEPTH)
    ref = deform(truth, material).solution.tip_deflection
    thick = dense(*outer_surface(*clean))
    out = []
    for seed in range(seeds):
        scan = analyse_mesh(*noisy(*thick, sigma, seed), DEFAULT_GRASP_DEPTH)
        s = scan.section.s
        clean_a = np.interp(s, truth.section.s, truth.section.area)
        clean_i = np.interp(s, truth.section.s, truth.section.inertia)
        row = []
        for area, inertia in ((None, None), (None, clean_i), (clean_a, None),
                              (clean_a, clean_i)):
            section = dataclasses.replace(
                scan.section, area=scan.section.area if area is None else area,
                inertia=scan.section.inertia if inertia is None else inertia)
            geometry = dataclasses.replace(scan, section=section)
            row.append(deform(geometry, material).solution.tip_deflection / ref - 1.0)
        out.append(row)
    return np.array(out) * 100.0


def run(args) -> int:
    """Print the table; return 0 (2 for an unknown object)."""
    import bench_scans
    print(f'decompose_scans {datetime.datetime.now().isoformat(timespec="seconds")} on '
          f'{platform.node()} ({cpu_model()}, {os.cpu_count()} cpus, load '
          f'{os.getloadavg()[0]:.1f}); sigma {args.sigma * 1e3:.2f} mm, {args.seeds} draws each')
    every = bench_scans.objects()
    chosen = [n for n in args.objects.split(',') if n] or list(every)
    unknown = sorted(set(chosen) - set(every))
    if unknown:
        print(f'decompose_scans: unknown objects {", ".join(unknown)}; expected some of '
              f'{", ".join(every)}', file=sys.stderr)
        return 2
    print(f'{"object":<12} {"sections":<14} {"sd %":>6} {"mean %":>7} {"max |.| %":>9}')
    for name in chosen:
        errors = decompose(every[name], args.sigma, args.seeds)
        for k, label in enumerate(ROWS):
            e = errors[:, k]
            print(f'{name if k == 0 else "":<12} {label:<14} {e.std():6.2f} {e.mean():+7.2f} '
                  f'{np.abs(e).max():9.2f}', flush=True)
    return 0


def main() -> int:
    """Parse the options; print the table (and write it with --write)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--sigma', type=float, default=0.0005, help='[m] vertex noise')
    parser.add_argument('--seeds', type=int, default=60, help='noise draws per object')
    parser.add_argument('--objects', default='', help='comma-separated object names '
                        '(default: all of bench_scans.py)')
    parser.add_argument('--write', metavar='PAGE', help='also write the output as a Markdown '
                        'page with its command and commit')
    args = parser.parse_args()
    return run_to_page(lambda: run(args), args.write,
                       "Where a noisy scan's sag error comes from (decompose_scans.py)", __file__)


if __name__ == '__main__':
    sys.exit(main())
