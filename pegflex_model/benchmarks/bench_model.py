# SPDX-License-Identifier: Apache-2.0
"""
Benchmark pegflex_model: scan -> features latency and the elastica solver vs solve_bvp.

Run from the workspace: ``source install/setup.bash && python
pegflex_model/benchmarks/bench_model.py`` (``--no-write`` to only print). Writes the figures
with date and machine to docs/benchmarks/model.md.
"""

import argparse
import datetime
from pathlib import Path
import platform
import time

import numpy as np
from pegflex_common.machine import cpu_model
from pegflex_model.beam import solve_beam
from pegflex_model.catalogue import make_strip_mesh
from pegflex_model.features import feature_vector
from pegflex_model.material import SILICONE_SHORE_A60
from pegflex_model.pipeline import model_mesh
from pegflex_model.reference import elastica_bvp
from pegflex_model.section import Section


def _times(fn, repeat: int) -> np.ndarray:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return np.array(out) * 1e3


def bench_pipeline(repeat: int) -> dict:
    """Return p50/p90 [ms] of mesh -> features for a ~10k-face strip."""
    mesh = make_strip_mesh(0.08, 0.015, 0.002, max_edge=0.002)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)

    def run():
        feature_vector(model_mesh(v, f, SILICONE_SHORE_A60, 0.0068))
    run()
    t = _times(run, repeat)
    return {'faces': int(f.shape[0]), 'p50': float(np.percentile(t, 50)),
            'p90': float(np.percentile(t, 90))}


def bench_elastica(repeat: int) -> dict:
    """Time both solvers at the cheapest setting that reaches 1 um on the tip."""
    section = Section.uniform(0.0732, 0.015, 0.002)
    m = SILICONE_SHORE_A60
    ref = elastica_bvp(section, m, tol=1e-10)
    points = next(n for n in range(5, 200) if abs(
        solve_beam(section, m, 0.0, 'elastica', points=n).tip_deflection - ref) < 1e-6)
    tol = next(t for t in (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5)
               if abs(elastica_bvp(section, m, tol=t) - ref) < 1e-6)
    ours = _times(lambda: solve_beam(section, m, 0.0, 'elastica', points=points), repeat)
    bvp = _times(lambda: elastica_bvp(section, m, tol=tol), max(repeat // 5, 5))
    err_ours = abs(solve_beam(section, m, 0.0, 'elastica', points=points).tip_deflection - ref)
    err_bvp = abs(elastica_bvp(section, m, tol=tol) - ref)
    return {'points': points, 'tol': tol, 'ours': float(np.median(ours)),
            'bvp': float(np.median(bvp)), 'err_ours': err_ours * 1e6, 'err_bvp': err_bvp * 1e6}


def main() -> None:
    """Run the benchmarks, print them, write docs/benchmarks/model.md."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--repeat', type=int, default=200)
    parser.add_argument('--no-write', action='store_true')
    args = parser.parse_args()
    pipe = bench_pipeline(args.repeat)
    ela = bench_elastica(args.repeat)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    machine = f'{" ".join(platform.uname())}; CPU {cpu_model()}'
    lines = [
        '# pegflex_model benchmarks', '',
        f'Date: {stamp}  ', f'Machine: {machine}  ',
        'Command: `source install/setup.bash && python pegflex_model/benchmarks/bench_model.py`',
        '', '| figure | value | goal |', '|---|---|---|',
        f'| scan -> features, {pipe["faces"]}-face mesh, p50 | {pipe["p50"]:.1f} ms | <= 20 ms |',
        f'| scan -> features, {pipe["faces"]}-face mesh, p90 | {pipe["p90"]:.1f} ms | |',
        f'| elastica Newton ({ela["points"]} points, tip error {ela["err_ours"]:.2f} um) | '
        f'{ela["ours"]:.3f} ms | |',
        f'| scipy solve_bvp (tol {ela["tol"]:g}, tip error {ela["err_bvp"]:.2f} um) | '
        f'{ela["bvp"]:.3f} ms | |',
        f'| speed-up at matched 1 um tip accuracy | {ela["bvp"] / ela["ours"]:.1f}x | >= 10x |',
        '', 'scan -> features is the core path (mesh arrays -> model_mesh -> feature_vector, '
        '80 mm strip, auto = elastica); the DDS hop is not included. Both solvers solve the '
        '80 mm strip (free length 73.2 mm) against solve_bvp at tol 1e-10.', '']
    text = '\n'.join(lines)
    print(text)
    if not args.no_write:
        out = Path(__file__).resolve().parents[2] / 'docs' / 'benchmarks' / 'model.md'
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f'wrote {out}')


if __name__ == '__main__':
    main()
