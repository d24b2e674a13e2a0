# SPDX-License-Identifier: Apache-2.0
"""
Issue #12 item 6 (core) measured: the model of a dense (~50k-face) scan, stage by stage.

Object: the catalogue's strip_60 (60 x 15 x 2 mm, silicone Shore A 60, grasp depth 6.8 mm,
pitch 0, beam model auto) remeshed uniformly to ~50k faces (pegflex_model.scans.dense); cases
  clean   the dense mesh as it is (section method 'slice')
  noisy   + isotropic Gaussian vertex noise sigma (default 0.5 mm), seed 0 ('robust')
  above   the dense mesh without its downward faces, scanned from above ('slice_closed')
For each: the p50 of model_mesh (wall and CPU time: the machine may be loaded, CPU time is
what the core costs), then the inclusive CPU time of each stage of one run (nested stages,
e.g. slice_sections inside profile, are indented and counted in their parent too), and the
sag against the coarse catalogue mesh's (the dense path decimates nothing: the deviation is
the method's, not a speed trade). Run from the workspace: ``python
pegflex_model/benchmarks/bench_dense.py [--repeat 20] [--sigma 0.0005] [--faces 50000]``
(ROS-free: PYTHONPATH=pegflex_model:pegflex_common is enough; ``--out FILE`` also writes the
figures there, e.g. docs/benchmarks/model_dense.md). To measure another version of the core
in the same way (before / after), put its source first on PYTHONPATH.
"""

import argparse
import datetime
import functools
from pathlib import Path
import platform
import time

import numpy as np
from pegflex_common.machine import cpu_model
from pegflex_model import geometry, pipeline
from pegflex_model.catalogue import CATALOGUE
from pegflex_model.features import feature_vector
from pegflex_model.pipeline import model_mesh
from pegflex_model.scans import dense, noisy, one_sided

#: The stages timed (module, function name, label), in the order they run; a name the core
#: measured lacks is skipped (an older core's ``_validate`` and ``_inspect`` are the stages
#: that ``_checked`` and ``_edges`` are now, under the same labels).
STAGES = (
    (geometry, '_checked', 'validate + face normals'),
    (geometry, '_validate', 'validate + face normals'),
    (geometry, '_edges', 'open edges + face angles'),
    (geometry, '_inspect', 'open edges + face angles'),
    (geometry, '_hull_candidates', 'hull candidates (exact)'),
    (geometry, '_canonical_frame', 'oriented box (exact)'),
    (geometry, '_robust_frame', 'principal axes (noisy)'),
    (geometry, '_volume_centroid', 'volume centroid'),
    (geometry, '_profile', 'profile (201 slices)'),
    (geometry, '_noise_estimate', 'noise estimate'),
    (geometry, '_robust_sections', 'robust sections'),
    (geometry, '_smoothed_normals', 'smoothed normals'),
    (geometry, '_check_strip', 'strip check (41 slices)'),
    (geometry, 'slice_sections', 'slice_sections (every call)'),
    (pipeline, 'deform', 'beam + NURBS'),
)
NESTED = {'slice_sections'}


def stage_times(v, f, material, grasp_depth) -> dict:
    """Return {stage: (calls, CPU ms)} of one model_mesh run, the stages wrapped meanwhile."""
    spent = {}
    saved = []
    for module, name, _ in STAGES:
        if not hasattr(module, name):
            continue
        original = getattr(module, name)
        saved.append((module, name, original))

        def timed(*args, _fn=original, _name=name, **kwargs):
            started = time.process_time()
            try:
                return _fn(*args, **kwargs)
            finally:
                calls, ms = spent.get(_name, (0, 0.0))
                spent[_name] = (calls + 1, ms + 1e3 * (time.process_time() - started))
        setattr(module, name, functools.wraps(original)(timed))
    try:
        started = time.process_time()
        model_mesh(v, f, material, grasp_depth)
        spent['total'] = (1, 1e3 * (time.process_time() - started))
    finally:
        for module, name, original in saved:
            setattr(module, name, original)
    return spent


def p50(fn, repeat: int) -> tuple:
    """Return (wall p50, CPU p50) [ms] of fn over ``repeat`` runs (after one warm-up)."""
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def main() -> int:
    """Print the figures; exit 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeat', type=int, default=20)
    parser.add_argument('--sigma', type=float, default=0.0005, help='[m] vertex noise')
    parser.add_argument('--faces', type=int, default=50000, help='faces of the dense mesh')
    parser.add_argument('--out', default='', help='also write the figures to this file')
    args = parser.parse_args()
    lines = []

    def say(text: str = '') -> None:
        print(text)
        lines.append(text)
    obj = CATALOGUE['strip_60']
    coarse = np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces)
    reference = model_mesh(*coarse, obj.material, obj.grasp_depth)
    ref_sag = reference.solution.tip_deflection
    ref_features = feature_vector(reference)
    thick = dense(*coarse, target_faces=args.faces)
    cases = (('clean', thick), ('noisy', noisy(*thick, args.sigma, 0)),
             ('above', one_sided(*thick)))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    say(f'Date: {stamp}')
    say(f'Machine: {" ".join(platform.uname())}; CPU {cpu_model()}')
    with open('/proc/loadavg') as load:
        say(f'Load average: {load.read().split()[0]} (2-core machine: wall > CPU when loaded)')
    say(f'strip_60, coarse mesh ({coarse[1].shape[0]} faces): sag {1e3 * ref_sag:.4f} mm')
    for name, (v, f) in cases:
        wall, cpu = p50(lambda: model_mesh(v, f, obj.material, obj.grasp_depth), args.repeat)
        result = model_mesh(v, f, obj.material, obj.grasp_depth)
        sag = result.solution.tip_deflection
        features = feature_vector(result)
        spent = stage_times(v, f, obj.material, obj.grasp_depth)
        say()
        say(f'{name}: {f.shape[0]} faces, method {result.geometry.quality.method}; '
            f'model_mesh p50 {wall:.1f} ms wall, {cpu:.1f} ms CPU (n = {args.repeat})')
        say(f'  sag {1e3 * sag:.4f} mm, {100 * (sag / ref_sag - 1.0):+.3f} % against the '
            f'coarse mesh; features max |diff| {np.max(np.abs(features - ref_features)):.2e}')
        for _, stage, label in STAGES:
            if stage in spent:
                calls, ms = spent[stage]
                indent = '    ' if stage in NESTED else '  '
                say(f'{indent}{label + f" x{calls}" * (calls > 1):<34} {ms:7.1f} ms CPU')
        say(f'  {"total (one run, wrapped)":<34} {spent["total"][1]:7.1f} ms CPU')
    say()
    say(f'Command: `python pegflex_model/benchmarks/bench_dense.py --repeat {args.repeat} '
        f'--sigma {args.sigma:g} --faces {args.faces}` (core: {geometry.__file__})')
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text('# pegflex_model: a dense scan, stage by stage\n\n```\n'
                                  + '\n'.join(lines) + '\n```\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
