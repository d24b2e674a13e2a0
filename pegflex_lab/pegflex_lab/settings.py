# SPDX-License-Identifier: Apache-2.0
"""
settings: does the best control point depend on the object? A search over task settings.

Issue #11 asks, where a single fixed cp does as well as the learned one, for a setting where
learning does pay. For each setting this command sweeps the study's training objects and its
held-out objects (:mod:`pegflex_model.study`) on a cp grid (the simulator's fast path, the
nominal object: the planner's own model is the truth here, no perturbation) and compares, on
the held-out objects, the fraction inserted by

- ``oracle``: the held-out object's own best cp of the grid (what any cp choice can reach);
- ``fixed_cp``: the one cp with the most training successes (ties: mean clearance), the
  strongest feature-blind baseline;
- ``nearest``: the best cp of the training object nearest in feature space;
- ``learned``: the density of the training successes (clearance-weighted, the cell's
  bandwidths) queried with the held-out object's features.

Settings: ``tip-levelled`` is the planner's P0 (the tip levelled in front of the hole: P0
already encodes the model's sag); ``hole N mm`` narrows the opening; ``fixed P0`` presents
every object at one gripper pitch and height (a feeder or fixture pose, not tip-levelled), so
the curve, not P0, has to bring each object's tip to the hole.

A pointer, not a result: the truth is the planner's model. What holds has to be tested on the
independent truth (``evaluate --truth independent``).
"""

import argparse
import datetime
import json
import os
import sys
from typing import Dict, List, Optional, Sequence

import numpy as np

from pegflex_lab.task import TASKS, TaskSetting


#: The settings compared, in order (:mod:`pegflex_lab.task`).
SETTINGS = tuple(TASKS.values())


def _sweep(names: Sequence[str], setting: TaskSetting, cps: np.ndarray
           ) -> Dict[str, np.ndarray]:
    from pegflex_common.cell_geometry import load
    from pegflex_executor.trajectory import PlanningError, TrajectoryLimits
    from pegflex_model.features import feature_vector
    from pegflex_sim import objects
    from pegflex_sim.evaluate import evaluate_fast, prepare, SweepSettings
    geometry = load()
    geometry = setting.geometry(geometry)
    limits, settings = TrajectoryLimits(), SweepSettings()
    success = np.zeros((len(names), len(cps)), dtype=bool)
    clearance = np.zeros((len(names), len(cps)))
    features = []
    for i, name in enumerate(names):
        obj = objects.resolve(name)
        deformation = objects.model(obj, 0.0, settings.model)
        features.append(feature_vector(deformation))
        start = setting.start(float(deformation.section.free_length), geometry, limits)
        try:
            prepared = prepare(name, deformation.section, obj.material, geometry, settings,
                               limits, start=start)
        except PlanningError:
            continue  # no plan: every cp fails
        success[i], clearance[i] = evaluate_fast(prepared, cps)
    return {'success': success, 'clearance': clearance, 'features': np.array(features)}


def compare(setting: TaskSetting, training: Sequence[str], held_out: Sequence[str],
            grid: int) -> Dict[str, object]:
    """Sweep both sets in one setting; return each choice's held-out fraction inserted."""
    from pegflex_learning.density import CompoundKDE, DensityConfig, QueryError
    from pegflex_sim.evaluate import control_points
    cps = control_points(grid)
    train, held = _sweep(training, setting, cps), _sweep(held_out, setting, cps)
    fixed = int(np.argmax(train['success'].sum(0) + 1e-3 * train['clearance'].mean(0)))
    rows = np.arange(len(held_out))
    dist = np.linalg.norm(held['features'][:, None, :] - train['features'][None, :, :], axis=2)
    nearest = np.argmin(dist, axis=1)
    best = np.argmax(train['success'] + 1e-3 * train['clearance'], axis=1)
    s = train['success']
    obj = np.repeat(np.asarray(training), len(cps)).reshape(len(training), len(cps))[s]
    kde = CompoundKDE.from_particles(obj, np.repeat(train['features'][:, None, :], len(cps),
                                                    axis=1)[s],
                                     np.broadcast_to(cps, s.shape + (3,))[s],
                                     train['clearance'][s], DensityConfig())
    learned = np.zeros(len(held_out), dtype=bool)
    for i, f in enumerate(held['features']):
        try:
            cp = kde.query(f).cp
        except QueryError:
            continue
        learned[i] = _judge_one(held_out[i], setting, np.asarray(cp))
    choice = {
        'oracle': held['success'].any(1),
        'fixed_cp': held['success'][:, fixed],
        'nearest': held['success'][rows, best[nearest]],
        'learned': learned,
    }
    return {'setting': setting.name, 'grid': grid, 'fixed_cp': cps[fixed].tolist(),
            'training_inserted_by_fixed_cp': float(s[:, fixed].mean()),
            'held_out': {k: {'inserted': int(v.sum()), 'objects': len(v)}
                         for k, v in choice.items()}}


def _judge_one(name: str, setting: TaskSetting, cp: np.ndarray) -> bool:
    return bool(_sweep([name], setting, cp.reshape(1, 3))['success'][0, 0])


def main(argv: Optional[List[str]] = None) -> int:
    """Run the settings search; print the table and write it (--out) as Markdown and JSON."""
    from pegflex_lab.paper_report import commit, machine
    from pegflex_model import study
    p = argparse.ArgumentParser(prog='settings', description=__doc__.split('\n')[1])
    p.add_argument('--grid', type=int, default=12, help='cp points per axis (default 12)')
    p.add_argument('--out', help='write settings.md and settings/results.json here')
    p.add_argument('--quick', action='store_true', help='4 training and 4 held-out objects, '
                   'a 4^3 grid: checks the path')
    args = p.parse_args(argv)
    training, held_out = study.training_names(), study.held_out_names()
    grid = args.grid
    if args.quick:
        training, held_out, grid = training[:4], held_out[:4], 4
    results = []
    for setting in SETTINGS:
        results.append(compare(setting, training, held_out, grid))
        print(_row(results[-1]), flush=True)
    if args.out:
        command = ' '.join(['settings'] + (sys.argv[1:] if argv is None else list(argv)))
        _write(args.out, results, command, len(training), machine(), commit())
    return 0


def _row(r: Dict[str, object]) -> str:
    h = r['held_out']
    cells = ' | '.join(f"{h[k]['inserted']}/{h[k]['objects']}"
                       for k in ('oracle', 'fixed_cp', 'nearest', 'learned'))
    return (f"| {r['setting']} | {cells} | ({', '.join(f'{v:.2f}' for v in r['fixed_cp'])}), "
            f"{100 * r['training_inserted_by_fixed_cp']:.0f} % of training |")


def _write(out: str, results: List[Dict[str, object]], command: str, n_training: int,
           machine: str, commit: str) -> None:
    os.makedirs(os.path.join(out, 'settings'), exist_ok=True)
    date = datetime.date.today().isoformat()
    with open(os.path.join(out, 'settings', 'results.json'), 'w') as f:
        json.dump({'date': date, 'machine': machine, 'commit': commit, 'command': command,
                   'results': results}, f, indent=1)
    lines = ['# Does the best control point depend on the object? (task settings)', '',
             f'Generated {date} on {machine}, commit {commit}, by `ros2run pegflex_lab '
             f'{command}`.', '', (__doc__ or '').split('\n\n', 1)[1].strip(), '',
             f'Held-out objects inserted (of {results[0]["held_out"]["oracle"]["objects"]}; '
             f'{n_training} training objects, a {results[0]["grid"]}^3 cp grid):', '',
             '| setting | oracle | fixed cp | nearest | learned | the fixed cp, and its '
             'training success |', '|---|---:|---:|---:|---:|---|']
    lines += [_row(r) for r in results]
    with open(os.path.join(out, 'settings.md'), 'w') as f:
        f.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
