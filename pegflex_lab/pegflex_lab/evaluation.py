# SPDX-License-Identifier: Apache-2.0
"""
``evaluate``: any density on any objects, every condition on the same paired trials (ROS-free).

Per object, the control point of each condition is chosen first, then all of them are judged
on the same ``trials`` draws of the stand-in's errors (:class:`pegflex_lab.standin.
Perturbation`), on the truth chosen (``independent``: the finite-element object of
:mod:`pegflex_lab.fem_truth`, a model family the planner does not use; ``model``: the
planner's own beam with perturbed parameters, the "model-consistent" condition):

- ``sim``: the argmax of the simulation density at the object's features;
- ``two_step``: the argmax of a density of experiences on the truth (``--two-step FILE``, the
  paper's 3.3.3), when given;
- ``two_step_supported``: ``two_step`` where its experiences support the object (a training
  object with a success on the truth lies within one sigma_o of its features), else ``sim``:
  the two-step density alone knows an object only through the few experiences of its nearest
  neighbours, and beyond one bandwidth they are a guess the simulation density makes better;
- ``fixed_cp``: the one control point that succeeds on the most training objects of the
  density's own sweep (ties: the larger mean clearance), the same for every object: the
  strongest baseline that ignores the features;
- ``nearest``: the best cp of the training object nearest in feature space;
- ``straight``: cp (0.5, 0.5, 0.5), the straight line from P0 to P1;
- ``camera``: the camera's correction of the model (:func:`pegflex_lab.experiments.
  correct_and_insert`), then the two-step density's cp (the simulation density's without one).

A condition whose density has no cp for the object (no particle near its features) is a
refusal: it is counted as failed trials, and the refusal is reported. Rates carry 95 % Wilson
intervals; ``pooled`` sums every object, ``pooled_inside`` the objects whose features lie
within one sigma_o of the training range.
"""

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
import functools
import json
import math
import os
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

#: Every condition, in the order of the tables.
CONDITIONS = ('sim', 'two_step', 'two_step_supported', 'fixed_cp', 'nearest', 'straight',
              'camera')
#: Truths a trial can be judged on.
TRUTHS = ('independent', 'model')
#: ``--quick``'s finite-element settings (coarse: for checking the path in CI, not figures).
QUICK_FEM = {'maxh': 0.006, 'order': 2, 'clamp_h': 0.003, 'n_stations': 21}
#: The finite-element truth's discretisations (``--fem``): ``fine`` is FemSettings' default
#: (order 2, maxh 2 mm: about 1.5 % stiffer than a finer mesh on the 80 mm strip), ``medium``
#: order 2 at maxh 3 mm (about 4 % stiffer, about 4x cheaper), ``quick`` :data:`QUICK_FEM`.
FEM_PRESETS = {'fine': {}, 'medium': {'maxh': 0.003}, 'quick': QUICK_FEM}


def load_arrays(path: str) -> Any:
    """Return the experiences of a dataset (npz/CSV export) or store (.sqlite) as arrays."""
    from pegflex_learning.store import ExperienceStore, read_arrays
    if not os.path.exists(path):
        raise ValueError(f'density file {path!r} does not exist')
    if path.endswith(('.sqlite', '.db')):
        with ExperienceStore(path, read_only=True) as store:
            return store.arrays()
    return read_arrays(path)


def store_task(path: str) -> Optional[str]:
    """Return the task setting a store's experiences were made in (None: not recorded)."""
    from pegflex_learning.store import ExperienceStore
    if not path.endswith(('.sqlite', '.db')):
        return None
    with ExperienceStore(path, read_only=True) as store:
        return store.metadata().get('task')


def best_fixed_cp(arrays: Any) -> Tuple[np.ndarray, int, int]:
    """
    Return the cp that succeeds on the most training objects, and on how many of how many.

    Only control points tried on every training object count (a sweep's grid); ties go to the
    larger mean minimal clearance (0 on a failure). :return: (cp (3,), successes, objects).
    """
    names = np.unique(arrays.object_id)
    cps = np.round(np.asarray(arrays.cp, dtype=np.float64), 9)
    keys, inverse = np.unique(cps, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    tried = np.zeros(len(keys), dtype=np.int64)
    wins = np.zeros(len(keys), dtype=np.int64)
    clear = np.zeros(len(keys))
    for name in names:
        mine = arrays.object_id == name
        seen = np.zeros(len(keys), dtype=bool)
        seen[inverse[mine]] = True
        tried += seen
        ok = mine & arrays.success
        np.add.at(wins, inverse[ok], 1)
        np.add.at(clear, inverse[ok], arrays.min_clearance[ok])
    everywhere = tried == len(names)
    if not np.any(everywhere):
        raise ValueError('no control point was tried on every training object (the fixed-cp '
                         'baseline needs a sweep grid shared by the objects)')
    candidates = np.flatnonzero(everywhere)
    order = np.lexsort((clear[candidates], wins[candidates]))  # by wins, then clearance
    best = int(candidates[order[-1]])
    return keys[best], int(wins[best]), int(len(names))


def fem_settings(preset: str) -> Any:
    """Return the FemSettings of a preset name (:data:`FEM_PRESETS`)."""
    from pegflex_lab.fem_truth import FemSettings
    if preset not in FEM_PRESETS:
        raise ValueError(f'fem must be one of {", ".join(FEM_PRESETS)}, got {preset!r}')
    return FemSettings(**FEM_PRESETS[preset])


@functools.lru_cache(maxsize=4)
def _density(path: str) -> Any:
    from pegflex_lab.experiments import Density
    return Density.load(path)


@functools.lru_cache(maxsize=4)
def _fixed(path: str) -> Tuple[Tuple[float, ...], int, int]:
    arrays = load_arrays(path)
    simulated = arrays.source == 'sim'
    if np.any(simulated):  # the baseline is chosen on the simulation sweep alone
        arrays = _subset(arrays, simulated)
    cp, wins, objects = best_fixed_cp(arrays)
    return tuple(float(v) for v in cp), wins, objects


def _subset(arrays: Any, keep: np.ndarray) -> Any:
    from dataclasses import fields, replace
    return replace(arrays, **{f.name: getattr(arrays, f.name)[keep] for f in fields(arrays)})


def evaluate_object(name: str, density_path: str, trials: int = 200,
                    truth: str = 'independent', seed: int = 0,
                    two_step_path: Optional[str] = None, perturbation: Any = None,
                    camera: bool = True, fem: str = 'fine', task: Optional[str] = None
                    ) -> Dict[str, Any]:
    """
    Judge every condition's cp for one object (catalogue name or mesh file) on paired trials.

    :return: a JSON-able dict: per condition ``successes``, ``trials``, ``rate``, ``low``,
        ``high`` (Wilson 95 %), ``clearance_m`` (mean minimal clearance, 0 on a failure) and
        ``cp`` (None when refused, with ``refused`` saying why); and the object's features,
        nearest training object and whether it lies inside the training range.
    :param fem: the finite-element truth's discretisation (:data:`FEM_PRESETS`; ``quick``
        checks the path, it gives no figure to report).
    :param task: the task setting's key (:mod:`pegflex_lab.task`; default tip-levelled): the
        density must have been swept in it.
    """
    from pegflex_common.cell_geometry import load
    from pegflex_learning.density import QueryError
    from pegflex_sim.evaluate import evaluate_fast
    from pegflex_lab.experiments import (Camera, correct_and_insert, EVALUATION, CAMERA_NOISE,
                                         Rate, STRAIGHT, standin)
    from pegflex_lab.standin import object_rng, Perturbation
    if truth not in TRUTHS:
        raise ValueError(f'truth must be one of {", ".join(TRUTHS)}, got {truth!r}')
    perturbation = perturbation or Perturbation()
    geometry = load()
    density = _density(density_path)
    real = _density(two_step_path) if two_step_path else None
    si = standin(name, geometry, perturbation, seed, truth=truth,
                 fem_settings=fem_settings(fem), task=task)
    nearest, distance = density.nearest(si.features)
    fixed, fixed_wins, fixed_objects = _fixed(density_path)
    cps: Dict[str, Optional[np.ndarray]] = {}
    refused: Dict[str, str] = {}

    def query(label: str, d: Any, features: np.ndarray) -> None:
        try:
            cps[label] = d.best_cp(features)
        except QueryError as exc:
            cps[label] = None
            refused[label] = str(exc)

    query('sim', density, si.features)
    supported = None
    if real is not None:
        query('two_step', real, si.features)
        supporter, support_distance = real.nearest(si.features) if real.training \
            else ('', math.inf)
        supported = support_distance <= real.config.sigma_o
        chosen = 'two_step' if supported else 'sim'
        cps['two_step_supported'] = cps[chosen]
        if chosen in refused:
            refused['two_step_supported'] = refused[chosen]
    cps['fixed_cp'] = np.array(fixed)
    cps['nearest'] = density.best_cp(density.training[nearest])
    cps['straight'] = np.array(STRAIGHT)
    methods = [m for m in CONDITIONS if m in cps]
    ready = [m for m in methods if cps[m] is not None]
    draws = perturbation.sample(object_rng(seed, si.obj.object_id, EVALUATION), trials)
    noise = object_rng(seed, si.obj.object_id, CAMERA_NOISE)
    width = len(methods) + int(camera)
    success = np.zeros((trials, width), dtype=bool)
    clearance = np.zeros((trials, width))
    stacked = np.array([cps[m] for m in ready]) if ready else np.zeros((0, 3))
    columns = [methods.index(m) for m in ready]
    camera_refused = 0
    for i, draw in enumerate(draws):
        t = si.truth(draw)
        if ready:
            s, c = evaluate_fast(t.prepared, stacked)
            success[i, columns], clearance[i, columns] = s, c
        if camera:
            fix = correct_and_insert(si, real or density, t, Camera(), noise)
            success[i, -1], clearance[i, -1] = fix.success, fix.clearance
            camera_refused += bool(fix.refused)
    rated = methods + (['camera'] if camera else [])
    conditions = {}
    for j, m in enumerate(rated):
        rate = Rate.of(success[:, j], clearance[:, j]).as_dict()
        conditions[m] = {'successes': rate['successes'], 'trials': rate['n'],
                         'rate': rate['rate'], 'low': rate['low'], 'high': rate['high'],
                         'clearance_m': rate['clearance_m'],
                         'cp': None if m == 'camera' or cps.get(m) is None
                         else np.asarray(cps[m]).tolist()}
        if m in refused:
            conditions[m]['refused'] = refused[m]
    if camera:
        conditions['camera']['refused_trials'] = camera_refused
    if supported is not None:
        conditions['two_step_supported'].update(
            density='two_step' if supported else 'sim', supporter=supporter,
            supporter_distance=support_distance if math.isfinite(support_distance) else None)
    return {'object': si.obj.object_id, 'source': si.obj.source, 'truth': truth,
            'task': si.task.key,
            'features': si.features.tolist(), 'inside': bool(density.inside(si.features)),
            'nearest': nearest, 'nearest_distance': distance,
            'fixed_cp_training_successes': f'{fixed_wins}/{fixed_objects}',
            'conditions': conditions}


def pool(objects: Sequence[Dict[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """Return each condition's successes and trials summed over objects, Wilson 95 %."""
    from pegflex_lab.experiments import wilson
    out: Dict[str, Dict[str, Any]] = {}
    for m in CONDITIONS:
        rows = [o['conditions'][m] for o in objects if m in o['conditions']]
        if not rows:
            continue
        k, n = sum(r['successes'] for r in rows), sum(r['trials'] for r in rows)
        low, high = wilson(k, n)
        out[m] = {'successes': k, 'trials': n, 'rate': k / n if n else math.nan, 'low': low,
                  'high': high, 'objects': len(rows),
                  'clearance_m': float(np.mean([r['clearance_m'] for r in rows]))}
    return out


def run(names: Sequence[str], density_path: str, trials: int = 200,
        truth: str = 'independent', seed: int = 0, two_step_path: Optional[str] = None,
        jobs: int = 1, scheduler: Optional[str] = None, camera: bool = True,
        progress: Any = None, fem: str = 'fine', task: Optional[str] = None
        ) -> Dict[str, Any]:
    """Evaluate every object (in parallel: ``jobs`` processes or a Dask ``scheduler``)."""
    from pegflex_lab.task import task as task_setting
    task = task_setting(task).key
    args = [(name, density_path, trials, truth, seed, two_step_path, None, camera, fem, task)
            for name in names]
    results: List[Dict[str, Any]] = []

    def done(result: Dict[str, Any]) -> None:
        results.append(result)
        if progress is not None:
            progress.advance(trials, result['object'])

    if scheduler:
        from distributed import as_completed as dask_completed, Client
        with Client(scheduler, timeout='30s') as client:
            futures = [client.submit(evaluate_object, *a, pure=False) for a in args]
            for future in dask_completed(futures):
                done(future.result())
    elif jobs <= 1 or len(args) == 1:
        for a in args:
            done(evaluate_object(*a))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool_:
            futures = [pool_.submit(evaluate_object, *a) for a in args]
            for future in as_completed(futures):
                done(future.result())
    order = {n: i for i, n in enumerate(names)}
    results.sort(key=lambda r: order.get(r['object'], len(order)))
    inside = [r for r in results if r['inside']]
    return {'truth': truth, 'trials': trials, 'seed': seed, 'quick': fem == 'quick',
            'fem': fem, 'task': task,
            'density': density_path,
            'two_step': two_step_path, 'objects': {r['object']: r for r in results},
            'pooled': pool(results), 'pooled_inside': pool(inside),
            'inside_objects': [r['object'] for r in inside]}


def text(result: Dict[str, Any]) -> str:
    """Return the per-object and pooled success table as text."""
    conditions = [m for m in CONDITIONS if m in result['pooled']]
    head = f'{"object":<24} {"in":>3} ' + ' '.join(f'{m:>20}' for m in conditions)
    lines = [f'truth: {result["truth"]}, {result["trials"]} paired trials per object and '
             f'condition, seed {result["seed"]}', head]

    def cell(r: Dict[str, Any]) -> str:
        return f'{100 * r["rate"]:5.1f} [{100 * r["low"]:4.1f},{100 * r["high"]:5.1f}]'

    for name, r in result['objects'].items():
        lines.append(f'{name:<24} {"y" if r["inside"] else "n":>3} ' + ' '.join(
            f'{cell(r["conditions"][m]) if m in r["conditions"] else "-":>20}'
            for m in conditions))
    for label in ('pooled', 'pooled_inside'):
        rows = result[label]
        if rows:
            lines.append(f'{label:<28} ' + ' '.join(
                f'{cell(rows[m]) if m in rows else "-":>20}' for m in conditions))
    return '\n'.join(lines)


def default_density() -> str:
    """Return the density the cell ships (pegflex_learning's data/paper_strips.npz)."""
    from pegflex_lab.paper_report import default_dataset
    return default_dataset()


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``evaluate``."""
    from pegflex_lab.task import DEFAULT_TASK, TASKS
    p = argparse.ArgumentParser(
        prog='evaluate', description='Success of every condition (sim density, two-step, '
        'best fixed cp, nearest object, straight line, camera) on paired trials of a truth.')
    p.add_argument('--objects', nargs='+', required=True, metavar='NAME_OR_MESH',
                   help='catalogue names, mesh files (STL, OBJ, PLY) or folders of meshes')
    p.add_argument('--density', default=None, help='simulation density: an npz/CSV export '
                   'or an experience store (.sqlite); default: the one the cell ships')
    p.add_argument('--two-step', default=None, metavar='FILE',
                   help='a density of experiences on the truth (two-step learning)')
    p.add_argument('--truth', choices=TRUTHS, default='independent',
                   help="independent (finite elements, default) or model (the planner's "
                   'beam with perturbed parameters)')
    p.add_argument('--trials', type=int, default=None,
                   help='paired trials per object (default 200; 12 with --quick)')
    p.add_argument('--quick', action='store_true', help='a coarse finite-element truth and '
                   'few trials: checks the path, gives no figure to report')
    p.add_argument('--fem', choices=sorted(FEM_PRESETS), default=None,
                   help="the finite-element truth's discretisation (default fine; quick with "
                   '--quick)')
    p.add_argument('--task', default=None, metavar='KEY',
                   help=f'task setting (pegflex_lab.task: {", ".join(TASKS)}; default '
                   f'{DEFAULT_TASK}); the densities must have been swept in it')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--no-camera', action='store_true', help='skip the camera condition')
    p.add_argument('--jobs', type=int, default=1, help='local processes')
    p.add_argument('--scheduler', help='Dask distributed scheduler, tcp://HOST:PORT')
    p.add_argument('--json', help='write the results here')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``evaluate`` (exit 0 on success, 2 on bad arguments, objects or files)."""
    from pegflex_sim import objects
    from pegflex_lab.sweep import Progress
    from pegflex_lab.task import task as task_setting
    args = build_parser().parse_args(argv)
    if args.trials is None:
        args.trials = 12 if args.quick else 200
    if args.trials < 1 or args.jobs < 1:
        print('evaluate: --trials and --jobs must be >= 1', file=sys.stderr)
        return 2
    if args.scheduler and not args.scheduler.startswith('tcp://'):
        print(f'evaluate: --scheduler must look like tcp://HOST:PORT, got {args.scheduler!r}',
              file=sys.stderr)
        return 2
    density = args.density or default_density()
    try:
        names = []
        for name in args.objects:
            names += objects.folder_meshes(name) if os.path.isdir(name) else [name]
        for name in names:
            objects.resolve(name)  # fail early on a bad name or file
        task = task_setting(args.task).key
        for path in [density] + ([args.two_step] if args.two_step else []):
            load_arrays(path)
            swept_in = store_task(path)
            if swept_in is not None and swept_in != task:
                raise ValueError(f'{path} holds experiences of task setting {swept_in!r}, '
                                 f'not {task!r}: pass --task {swept_in} or another density')
    except (objects.ObjectError, ValueError) as exc:
        print(f'evaluate: {exc}', file=sys.stderr)
        return 2
    bar = Progress(len(names) * args.trials, enabled=not args.no_progress, name='evaluate',
                   unit='trials')
    start = time.monotonic()
    result = run(names, density, args.trials, args.truth, args.seed, args.two_step,
                 args.jobs, args.scheduler, not args.no_camera, bar,
                 args.fem or ('quick' if args.quick else 'fine'), task)
    result['seconds'] = time.monotonic() - start
    print(text(result))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
