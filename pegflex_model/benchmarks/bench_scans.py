# SPDX-License-Identifier: Apache-2.0
"""
Issue #12 items 3 and 4 measured: the sag of scans as scanners make them against the clean mesh.

Objects: the paper's strips (40/60/80 x 15 x 2 mm, pegflex_model.validate) and the four shipped
meshes (pegflex_lab/data/meshes), silicone Shore A 60, grasp depth 6.8 mm, pitch 0, beam model
auto. Conditions (pegflex_model.scans), each against the clean mesh's own sag:
  dense        its outer surface (scans.outer_surface) remeshed uniformly to ~50k faces
               (scans.dense: netgen, as a scanner's reconstruction), no noise
  noise        dense + isotropic Gaussian vertex noise sigma (default 0.5 mm), seeds 0..N-1
  one-sided    the clean mesh without its downward faces (scanned from above)
  one-sided-d  the same, dense
  holes        dense, 5 patches of faces of radius 1 mm deleted (seeded)
  above+noise  one-sided-d + the same vertex noise, seeds 0..N-1 (a scan from above as a
               scanner makes it; the issue sets no goal for the two together)
  above+support  the same draws with the plane the part lies on given (the clean mesh's
               lowest plane, normal +z: the conveyor the cell knows; analyse_mesh's support)
  oracle       a reference, not a method: the dense clean mesh with each of its planes moved
               along its normal by the mean noise of the plane's own vertices (the draw's
               noise, seeds 0..N-1), modelled exactly: what a model that knew which face every
               vertex lies on, and averaged each face's noise, would get (a vertex on several
               planes moves by the sum: exact where they meet square, close on the taper)
Prints one row per object and condition: sag [mm], error [%], section method, verdict; then per
object the noise draws' error (mean, sd, range, draws beyond the 5 % goal), the oracle's and
the above+noise draws' (beyond 10 %, refusals counted as misses), the largest error per
condition against the goals (5 % for noise, 10 % for one-sided) and the non-strips' refusals.
Nothing here is tuned; run (workspace root, after `source install/setup.bash`):
python pegflex_model/benchmarks/bench_scans.py [--sigma 0.0005] [--seeds 3] [--faces 50000]
[--objects strip_40,notched_60] [--write docs/benchmarks/scans.md]
"""

import argparse
import datetime
import glob
import os
import platform
import sys
import time

import numpy as np

from pegflex_common.machine import cpu_model, run_to_page
from pegflex_model.catalogue import CATALOGUE, make_strip_mesh
from pegflex_model.constants import DEFAULT_GRASP_DEPTH
from pegflex_model.geometry import MeshError
from pegflex_model.pipeline import model_mesh
from pegflex_model.scans import dense, holed, noisy, non_strips, one_sided, outer_surface
from pegflex_model.validate import THICKNESS, WIDTH

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED = os.path.join(HERE, '..', '..', 'pegflex_lab', 'data', 'meshes')


def objects() -> dict:
    """Return {name: (vertices, faces)} of the paper's strips and the shipped meshes [m]."""
    import trimesh
    out = {}
    for length in (40, 60, 80):
        mesh = make_strip_mesh(length * 1e-3, WIDTH, THICKNESS)
        out[f'strip_{length}'] = (mesh.vertices, mesh.faces)
    for path in sorted(glob.glob(os.path.join(SHIPPED, '*.stl'))):
        mesh = trimesh.load(path)
        out[os.path.basename(path)[:-4]] = (mesh.vertices, mesh.faces)
    return out


def oracle(vertices: np.ndarray, faces: np.ndarray, sigma: float, seed: int) -> tuple:
    """Return the oracle mesh of a noise draw (the module docstring): planes moved, exact."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1)[:, None]
    key = np.column_stack([np.round(n, 3), np.round((n * tri[:, 0]).sum(1) * 1e5)])
    _, plane = np.unique(key, axis=0, return_inverse=True)
    plane = plane.ravel()
    pairs = np.unique(np.column_stack([np.repeat(plane, 3), f.reshape(-1)]), axis=0)
    normal = np.zeros((plane.max() + 1, 3))
    normal[plane] = n
    noise = noisy(v, f, sigma, seed)[0] - v
    along = np.einsum('ij,ij->i', noise[pairs[:, 1]], normal[pairs[:, 0]])
    offset = np.bincount(pairs[:, 0], along) / np.bincount(pairs[:, 0])
    moved = v.copy()
    np.add.at(moved, pairs[:, 1], offset[pairs[:, 0]][:, None] * normal[pairs[:, 0]])
    return moved, f


def sag(mesh, support=None) -> tuple:
    """Return (tip deflection [mm], method, verdict) of a mesh, or (None, '-', refusal)."""
    material = CATALOGUE['strip_60'].material
    try:
        result = model_mesh(mesh[0], mesh[1], material, DEFAULT_GRASP_DEPTH, support=support)
    except MeshError as exc:
        return None, '-', f'refused: {exc}'
    quality = result.geometry.quality
    return result.solution.tip_deflection * 1e3, quality.method, quality.summary()


def main() -> int:
    """Parse the options; print the table (and write it with --write); exit 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--sigma', type=float, default=0.0005, help='[m] vertex noise')
    parser.add_argument('--seeds', type=int, default=3, help='noise draws per object')
    parser.add_argument('--faces', type=int, default=50000, help='faces of the dense mesh')
    parser.add_argument('--objects', default='', help='comma-separated object names '
                        '(default: all; the non-strips only with all)')
    parser.add_argument('--write', metavar='PAGE', help='also write the output as a Markdown '
                        'page with its command and commit (docs/benchmarks/scans.md)')
    args = parser.parse_args()
    return run_to_page(lambda: run(args), args.write,
                       'Scans as scanners make them: sag against the clean mesh (bench_scans.py)',
                       __file__)


def run(args) -> int:
    """Print the table (main's options); return 0."""
    print(f'bench_scans {datetime.datetime.now().isoformat(timespec="seconds")} on '
          f'{platform.node()} ({cpu_model()}, {os.cpu_count()} cpus, load '
          f'{os.getloadavg()[0]:.1f})')
    worst = {}
    draws = {}
    print(f'{"object":<12} {"condition":<18} {"faces":>6} {"sag mm":>8} {"error":>7} '
          f'{"method":<12} {"s":>5}  verdict')
    chosen = [n for n in args.objects.split(',') if n]
    every = objects()
    unknown = sorted(set(chosen) - set(every))
    if unknown:
        print(f'bench_scans: unknown objects {", ".join(unknown)}; expected some of '
              f'{", ".join(every)}', file=sys.stderr)
        return 2
    for name, clean in every.items():
        if chosen and name not in chosen:
            continue
        reference, _, _ = sag(clean)
        thick = dense(*outer_surface(*clean), target_faces=args.faces)
        cases = [('dense', thick), ('one-sided', one_sided(*clean)),
                 ('one-sided-d', one_sided(*thick)),
                 ('holes', holed(*thick, holes=5, radius=0.001, seed=1))]
        cases += [(f'noise s{seed}', noisy(*thick, args.sigma, seed))
                  for seed in range(args.seeds)]
        cases += [(f'oracle s{seed}', oracle(*thick, args.sigma, seed))
                  for seed in range(args.seeds)]
        above = one_sided(*thick)
        cases += [(f'above+noise s{seed}', noisy(*above, args.sigma, seed))
                  for seed in range(args.seeds)]
        cases += [(f'above+support s{seed}', noisy(*above, args.sigma, seed))
                  for seed in range(args.seeds)]
        floor = (np.array([0.0, 0.0, float(np.min(clean[0][:, 2]))]), np.array([0.0, 0.0, 1.0]))
        print(f'{name:<12} {"clean":<18} {len(clean[1]):>6} {reference:8.3f} {"":>7}')
        for condition, mesh in cases:
            started = time.perf_counter()
            key = condition.split()[0]
            value, method, verdict = sag(mesh, floor if key == 'above+support' else None)
            took = time.perf_counter() - started
            if value is None:
                worst[key] = max(worst.get(key, 0.0), float('inf'))
                draws.setdefault((key, name), []).append(float('nan'))
                print(f'{"":<12} {condition:<18} {len(mesh[1]):>6} {"-":>8} {"-":>7} '
                      f'{method:<12} {took:5.2f}  {verdict}')
                continue
            error = value / reference - 1.0
            worst[key] = max(worst.get(key, 0.0), abs(error))
            if key in ('noise', 'oracle', 'above+noise', 'above+support'):
                draws.setdefault((key, name), []).append(100 * error)
            print(f'{"":<12} {condition:<18} {len(mesh[1]):>6} {value:8.3f} '
                  f'{100 * error:+6.2f}% {method:<12} {took:5.2f}  {verdict}')
    print()
    for kind, bound in (('noise', 5.0), ('oracle', 5.0), ('above+noise', 10.0),
                        ('above+support', 5.0)):
        print(f'{kind}: sigma {1e3 * args.sigma:g} mm, {args.seeds} draws per object: error [%]'
              f'{" (refused draws: nan)" if kind.startswith("above") else ""}')
        for (key, name), errors in draws.items():
            if key != kind:
                continue
            e = np.array(errors)
            ok = e[np.isfinite(e)]
            refused = e.size - ok.size
            if not ok.size:
                print(f'{name:<12} refused in all {e.size}')
                continue
            print(f'{name:<12} mean {ok.mean():+5.2f} sd {ok.std():4.2f} range {ok.min():+5.1f}'
                  f' .. {ok.max():+5.1f}  beyond {bound:g} %: '
                  f'{int(np.sum(np.abs(ok) > bound)) + refused} of {e.size}'
                  f'{f" ({refused} refused)" if refused else ""}')
        print()
    goals = {'noise': 0.05, 'one-sided': 0.10, 'one-sided-d': 0.10}
    for key, value in worst.items():
        goal = goals.get(key)
        text = f' (goal {100 * goal:.0f} %: {"met" if value <= goal else "MISSED"})' \
            if goal else ''
        print(f'largest |error| {key:<12} {100 * value:6.2f} %{text}')
    if chosen:
        return 0
    print()
    for name, mesh in non_strips().items():
        value, _, verdict = sag(mesh)
        print(f'{name:<14} {"modelled" if value is not None else ""} {verdict}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
