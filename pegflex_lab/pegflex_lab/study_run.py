# SPDX-License-Identifier: Apache-2.0
"""
``study``: does the learning matter? The dense catalogue, judged on the independent truth.

One command (``ros2run pegflex_lab study --out docs --jobs 2``) runs, in order:

1. the sweep of the study's training objects (:mod:`pegflex_model.study`, the cp grid on the
   planner's model, as the paper's simulation) into a density, and how close its objects lie in
   feature space against sigma_o;
2. the independent truth's validation (:mod:`pegflex_lab.fem_truth`): its maximum deflection
   of the paper's strips against Table 2's measurements, and the model-form gap to the
   planner's model (sag and tip angle at pitch 0) for every held-out object;
3. two-step learning (paper 3.3.3): ``--learn`` cps per training object sampled from the
   simulation density and tried on the independent truth, a density of those experiences;
4. :func:`pegflex_lab.evaluation.run` on the held-out objects (read from STL files with their
   sidecars), on the independent truth and, for comparison, on the model-consistent one;

in the task setting ``--task`` (:mod:`pegflex_lab.task`), and writes ``study-TASK.md``
(rendered from ``study_template.md`` beside this file) and ``study/TASK/results.json`` into
``--out``, TASK the setting's key. Every figure on the page comes from the run.
"""

import argparse
import datetime
import json
import os
import string
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

#: The goal's margin for the camera condition (issue: at least 99 %).
CAMERA_GOAL = 0.99


def _fresh(path: str) -> str:
    """Return ``path``'s partial file, emptied: written there, then moved into place."""
    partial = path + '.partial'
    for leftover in (partial, partial + '.acks'):
        if os.path.exists(leftover):
            os.remove(leftover)
    return partial


def _settle(partial: str, path: str) -> None:
    os.replace(partial, path)
    if os.path.exists(partial + '.acks'):
        os.replace(partial + '.acks', path + '.acks')


def sweep_density(names: Sequence[str], grid: int, folder: str, jobs: int,
                  task: str = 'tip-levelled') -> str:
    """Sweep the training objects into a store in ``folder``; return the store's path."""
    from pegflex_lab.sweep import sweep
    store = os.path.join(folder, f'training-{task}-grid{grid}.sqlite')
    if not os.path.exists(store):
        partial = _fresh(store)
        sweep(list(names), grid, store=partial, state=store + '.sweep', jobs=jobs,
              progress=False, log=lambda _: None, task=task)
        _settle(partial, store)
    return store


def two_step_density(density: Any, names: Sequence[str], folder: str, learn: int,
                     seed: int, fem: str, task: str, jobs: int) -> str:
    """
    Run step 2 (paper 3.3.3) of the training objects on the independent truth; return its store.

    ``learn`` cps per object sampled from the simulation density, each tried once on the
    finite-element truth with its own draw of the stand-in's errors (the object's systematic
    E error from the seed), kept as ``real`` experiences (:func:`pegflex_lab.experiments.
    two_step`). Reused from ``folder`` when it was made with the same arguments.
    """
    from pegflex_common.cell_geometry import load
    from pegflex_lab.evaluation import fem_settings
    from pegflex_lab.experiments import two_step
    store = os.path.join(folder, f'two-step-{task}-{fem}-learn{learn}-seed{seed}-'
                         f'{len(names)}objects.sqlite')
    if not os.path.exists(store):
        partial = _fresh(store)
        two_step(density, names, load(), learn=learn, evaluate=0, seed=seed,
                 store_path=partial, truth='independent', fem_settings=fem_settings(fem),
                 task=task, jobs=jobs)
        _settle(partial, store)
    return store


def catalogue_spacing(density: Any) -> Dict[str, Any]:
    """Return the training objects' nearest-neighbour distances in feature space."""
    names = sorted(density.training)
    f = np.array([density.training[n] for n in names])
    d = np.linalg.norm(f[:, None] - f[None], axis=2)
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    sigma = density.config.sigma_o
    return {'objects': len(names), 'sigma_o': sigma, 'median': float(np.median(nearest)),
            'max': float(nearest.max()), 'closer_than_sigma_o': int(np.sum(nearest < sigma))}


def fem_table2(settings: Any = None) -> List[Dict[str, Any]]:
    """Return the independent truth's tip deflection of the paper's strips beside Table 2."""
    from pegflex_model.catalogue import make_strip_mesh
    from pegflex_model.constants import DEFAULT_GRASP_DEPTH
    from pegflex_model.material import Material
    from pegflex_model.validate import deflection_mm, DENSITY, TABLE_2, THICKNESS, WIDTH
    from pegflex_lab.fem_truth import FemSettings, FemTruth
    rows = []
    for length, youngs, measured, _ in TABLE_2:
        mesh = make_strip_mesh(length * 1e-3, WIDTH, THICKNESS)
        material = Material(density=DENSITY, youngs_modulus=youngs * 1e6)
        fem = FemTruth(mesh.vertices, mesh.faces, DENSITY, youngs * 1e6, material.poisson_ratio,
                       DEFAULT_GRASP_DEPTH, 'min_x', settings or FemSettings())
        start = time.perf_counter()
        truth = 1e3 * fem.tip_deflection(0.0)
        seconds = time.perf_counter() - start
        planner = deflection_mm(length, youngs, 'auto')
        rows.append({'length_mm': length, 'youngs_mpa': youngs, 'measured_mm': measured,
                     'poisson_ratio': material.poisson_ratio,
                     'grasp_mm': 1e3 * DEFAULT_GRASP_DEPTH,
                     'fem_mm': truth, 'planner_mm': planner, 'seconds': seconds,
                     'fem_error_mm': None if measured is None else truth - measured,
                     'planner_error_mm': None if measured is None else planner - measured})
    return rows


def _gap(name: str, settings: Any, task: str) -> Dict[str, Any]:
    from pegflex_common.cell_geometry import load
    from pegflex_sim.objects import model, resolve
    from pegflex_lab.standin import StandIn
    from pegflex_lab.task import task as task_setting
    obj = resolve(name)
    planned = model(obj).solution
    si = StandIn(obj, load(), truth='independent', fem_settings=settings,
                 task=task_setting(task))
    s, x, z = si._fem.table.shape(0.0, 1.0, 0.0)
    angle = float(np.arctan2(z[-1] - z[-2], x[-1] - x[-2]))
    return {'object': obj.object_id, 'planner_sag_mm': 1e3 * planned.tip_deflection,
            'fem_sag_mm': -1e3 * float(z[-1]),
            'planner_tip_angle_deg': float(np.degrees(planned.tip_angle)),
            'fem_tip_angle_deg': float(np.degrees(angle)),
            'fem_table_s': float(si._fem.table.info.get('seconds', float('nan')))}


def model_form_gap(names: Sequence[str], settings: Any = None, jobs: int = 1,
                   task: str = 'tip-levelled') -> List[Dict[str, Any]]:
    """
    Return, per object, the planner's and the independent truth's sag and tip angle.

    Builds (or reads from the cache) every object's FEM table of the task setting's pitches,
    in ``jobs`` processes.
    """
    if jobs <= 1:
        return [_gap(name, settings, task) for name in names]
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_gap, names, [settings] * len(names), [task] * len(names)))


def two_step_summary(path: str) -> Dict[str, Any]:
    """Return the two-step store's experiences and successes, in all and per object."""
    from pegflex_lab.evaluation import load_arrays
    arrays = load_arrays(path)
    names = sorted(set(arrays.object_id.tolist()))
    per = {n: int(np.sum(arrays.success[arrays.object_id == n])) for n in names}
    return {'experiences': int(len(arrays.success)), 'successes': int(arrays.success.sum()),
            'objects': len(names), 'objects_without_success': sum(v == 0 for v in per.values()),
            'successes_per_object': per}


def rate_text(r: Optional[Dict[str, Any]]) -> str:
    if not r:
        return '-'
    return (f'{100 * r["rate"]:.1f} % [{100 * r["low"]:.1f}, {100 * r["high"]:.1f}] '
            f'({r["successes"]}/{r["trials"]})')


def goals(pooled: Dict[str, Any]) -> List[str]:
    """Return the goals' verdicts in words, from the pooled held-out figures."""
    out = []
    learned = ['two_step', 'two_step_supported'] if 'two_step' in pooled else ['sim']
    for method in learned:
        for baseline in ('fixed_cp', 'nearest'):
            a, b = pooled.get(method), pooled.get(baseline)
            if a and b:
                won = a['low'] > b['high']
                out.append(f'- `{method}` beats `{baseline}` with non-overlapping intervals: '
                           f'**{"met" if won else "not met"}** ({rate_text(a)} against '
                           f'{rate_text(b)}).')
    cam = pooled.get('camera')
    if cam:
        out.append(f'- `camera` at least {100 * CAMERA_GOAL:.0f} %: '
                   f'**{"met" if cam["rate"] >= CAMERA_GOAL else "not met"}** ({rate_text(cam)}).')
    if 'two_step' not in pooled:
        out.append('- `two_step` (experiences on the independent truth, paper 3.3.3) was not '
                   'run by this command: the goal is stated on `sim` instead.')
    return out


def render(results: Dict[str, Any]) -> str:
    """Return the page (study_template.md with every figure from ``results``)."""
    from pegflex_lab.evaluation import CONDITIONS
    meta = results['meta']
    ind, mod = results['independent'], results.get('model')
    conditions = [m for m in CONDITIONS if m in ind['pooled']]
    head = '| object | inside | nearest | ' + ' | '.join(conditions) + \
        ' |\n|---|---|---:|' + '---:|' * len(conditions)
    rows = [head]
    sigma = results['spacing']['sigma_o']
    for name, r in ind['objects'].items():
        rows.append(f'| {name} | {"yes" if r["inside"] else "no"} | '
                    f'{r["nearest_distance"] / sigma:.1f} | ' + ' | '.join(
                        rate_text(r['conditions'].get(m)) for m in conditions) + ' |')
    pooled = [f'| pooled, independent truth | {len(ind["objects"])} | | ' + ' | '.join(
        rate_text(ind['pooled'].get(m)) for m in conditions) + ' |',
        f'| pooled inside the training range, independent truth | '
        f'{len(ind["inside_objects"])} | | ' + ' | '.join(
            rate_text(ind['pooled_inside'].get(m)) for m in conditions) + ' |',
        ] + ([f'| pooled, model-consistent truth | {len(mod["objects"])} | | ' + ' | '.join(
            rate_text(mod['pooled'].get(m)) for m in conditions) + ' |'] if mod else [])
    t2 = ['| strip | E [MPa] | measured | independent truth (FEM) | error | planner (auto) | '
          'error | FEM solve [s] |', '|---|---:|---:|---:|---:|---:|---:|---:|']
    for r in results['table2']:
        def mm(v):
            return '-' if v is None else f'{v:.2f}'
        t2.append(f'| {r["length_mm"]} mm | {r["youngs_mpa"]} | {mm(r["measured_mm"])} | '
                  f'{r["fem_mm"]:.2f} | {mm(r["fem_error_mm"])} | {r["planner_mm"]:.2f} | '
                  f'{mm(r["planner_error_mm"])} | {r["seconds"]:.1f} |')
    gap = ['| object | planner sag [mm] | FEM sag [mm] | gap | planner tip angle [deg] | '
           'FEM tip angle [deg] | FEM table [s] |', '|---|---:|---:|---:|---:|---:|---:|']
    for r in results['gap']:
        rel = (r['planner_sag_mm'] - r['fem_sag_mm']) / max(abs(r['fem_sag_mm']), 1e-9)
        gap.append(f'| {r["object"]} | {r["planner_sag_mm"]:.2f} | {r["fem_sag_mm"]:.2f} | '
                   f'{100 * rel:+.1f} % | {r["planner_tip_angle_deg"]:.1f} | '
                   f'{r["fem_tip_angle_deg"]:.1f} | {r["fem_table_s"]:.0f} |')
    sp = results['spacing']
    fixed = next(iter(ind['objects'].values()))['conditions']['fixed_cp']['cp']
    from pegflex_lab.task import task as task_setting
    chosen = task_setting(meta.get('task'))
    task_text = ("P0 is the planner's, the modelled tip levelled in front of the hole"
                 if chosen.start_pitch is None else
                 f'every object presented at gripper pitch {chosen.start_pitch:g} rad, '
                 f'{1e3 * chosen.start_dz:+g} mm from the hole centre in height, the straight '
                 "tip standoff in front of the hole; P1 is the planner's")
    if chosen.hole_height is not None:
        task_text += f'; the hole {1e3 * chosen.hole_height:g} mm high'
    two = results.get('two_step')
    if two:
        two_text = (
            '## Two-step learning on the independent truth (paper 3.3.3)\n\n'
            f'Per training object, {meta["learn"]} cps sampled from the simulation density, '
            "each tried once on the independent truth with its own draw of the stand-in's "
            "errors (the object's systematic E error drawn from the seed); the two-step "
            'density is built from those experiences alone (the same bandwidths and '
            f'clearance weighting): {two["successes"]} successes of {two["experiences"]} '
            f'over {two["objects"]} objects, {two["objects_without_success"]} objects '
            'without any success.')
    else:
        two_text = ('## Two-step learning\n\nNot run by this command (`--learn 0`): the '
                    'goals are stated on `sim`.')
    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, 'study_template.md')) as f:
        template = string.Template(f.read())
    return template.substitute(
        date=meta['date'], machine=meta['machine'], commit=meta['commit'],
        task=chosen.key, task_name=chosen.name, task_text=task_text, two_step=two_text,
        held_seed=meta.get('held_out_seed', 23),  # 23: the first draw, before it was named
        held_varying=sum(not n.split('_', 2)[-1].startswith('uniform')
                         for n in ind['objects']),
        seconds=f'{meta["seconds"]:.0f}', command=meta['command'], seed=meta['seed'],
        trials=ind['trials'], grid=meta['grid'], training=sp['objects'],
        held_out=len(ind['objects']), sigma_o=sp['sigma_o'], nn_median=f'{sp["median"]:.3f}',
        nn_max=f'{sp["max"]:.3f}', nn_close=sp['closer_than_sigma_o'],
        fixed_cp=', '.join(f'{v:.3f}' for v in fixed),
        fixed_wins=next(iter(ind['objects'].values()))['fixed_cp_training_successes'],
        nu=results['table2'][0]['poisson_ratio'], grasp=f'{results["table2"][0]["grasp_mm"]:.1f}',
        fem=meta['fem'],
        quick=' (**--quick: a coarse truth and few trials; no figure here is a result**)'
        if meta['quick'] else '',
        table2='\n'.join(t2), gap='\n'.join(gap), results='\n'.join(rows + pooled),
        goals='\n'.join(goals(ind['pooled_inside'] or ind['pooled'])),
        retired=retired_text(results))


def render_again(args: argparse.Namespace) -> int:
    """``study --render``: the page again from results.json (retired draws read anew)."""
    from pegflex_lab.task import task as task_setting
    try:
        key = task_setting(args.task).key
    except ValueError as exc:
        print(f'study: {exc}', file=sys.stderr)
        return 2
    page, data = outputs(args.out, key)
    if not os.path.exists(data):
        print(f'study: --render needs {data} (written by a run)', file=sys.stderr)
        return 2
    with open(data) as f:
        results = json.load(f)
    results['retired'] = retired_draws(data)
    with open(data, 'w') as f:
        json.dump(results, f, indent=1)
    with open(page, 'w') as f:
        f.write(render(results))
    print(f'study: wrote {page} from {data}')
    return 0


def _fem_text(settings: Any) -> str:
    from pegflex_lab.fem_truth import FemSettings
    s = settings or FemSettings()
    return (f'order {s.order}, maxh {1e3 * s.maxh:g} mm, {1e3 * s.clamp_h:g} mm along the '
            'clamp lines')


def outputs(out: str, task: str) -> Tuple[str, str]:
    """Return the page and the results file of a task setting's study in ``out``."""
    return (os.path.join(out, f'study-{task}.md'),
            os.path.join(out, 'study', task, 'results.json'))


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``study``."""
    from pegflex_lab.task import DEFAULT_TASK, TASKS
    p = argparse.ArgumentParser(prog='study', description='The learning study: the dense '
                                'catalogue swept, the held-out set judged on the independent '
                                'truth; writes study-TASK.md and study/TASK/results.json.')
    p.add_argument('--out', default='docs', help='output directory (default docs)')
    p.add_argument('--jobs', type=int, default=1, help='local processes')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--trials', type=int, default=None, help='paired trials per held-out '
                   'object and condition (default 200; 3 with --quick)')
    p.add_argument('--held-out', type=int, default=None, metavar='N',
                   help='the first N held-out objects (default all; 2 with --quick)')
    p.add_argument('--cache', default=os.path.join('~', '.cache', 'pegflex', 'study'),
                   help='where the training sweep is kept between runs')
    p.add_argument('--fem', choices=('fine', 'medium', 'quick'), default=None,
                   help="the finite-element truth's discretisation (default fine)")
    p.add_argument('--truths', default='independent,model',
                   help='the truths to evaluate on, comma-separated (default independent,model; '
                   'the model-consistent one is a comparison)')
    p.add_argument('--task', default=None, metavar='KEY',
                   help=f'task setting (pegflex_lab.task: {", ".join(TASKS)}; default '
                   f'{DEFAULT_TASK})')
    p.add_argument('--learn', type=int, default=None, metavar='N',
                   help='two-step learning: N cps per training object tried on the '
                   'independent truth (default 200; 4 with --quick; 0: no two-step)')
    p.add_argument('--quick', action='store_true', help='a 4^3 grid, a coarse truth, few '
                   'objects and trials: checks every path, gives no result')
    p.add_argument('--render', action='store_true', help='write the page again from the '
                   "setting's results.json in --out (and its retired draws), without a run")
    return p


def retired_draws(data: str) -> List[Dict[str, Any]]:
    """
    Return the retired held-out draws' pooled results kept beside a results file.

    A held-out draw judges once: a draw seen when a method was chosen is retired, and its run's
    results.json is kept as ``retired/seed-N.json`` beside the current one, so the page shows
    every draw the method was judged on, each with its own run's commit.
    """
    import glob
    out = []
    for path in sorted(glob.glob(os.path.join(os.path.dirname(data), 'retired', '*.json'))):
        with open(path) as f:
            old = json.load(f)
        ind = old['independent']
        out.append({'file': os.path.relpath(path, os.path.dirname(data)),
                    'held_out_seed': old['meta'].get('held_out_seed', 23),
                    'commit': old['meta']['commit'], 'date': old['meta']['date'],
                    'objects': len(ind['objects']), 'inside': len(ind['inside_objects']),
                    'pooled_inside': ind['pooled_inside'],
                    'farthest_sigma': max(r['nearest_distance'] for r in ind['objects'].values())
                    / old['spacing']['sigma_o']})
    return out


def retired_text(results: Dict[str, Any]) -> str:
    """Return the page's section on the retired held-out draws ('' when there are none)."""
    from pegflex_lab.evaluation import CONDITIONS
    draws = results.get('retired') or []
    if not draws:
        return ''
    current = results['independent']
    conditions = [m for m in CONDITIONS if m in current['pooled_inside']]
    rows = ['## Every held-out draw this setting was judged on', '',
            'Pooled inside the training range, independent truth; the retired draws from their '
            "own runs' results (kept in `study/" + results['meta']['task'] + '/retired/`).', '',
            '| draw | run | objects inside | farthest from training [sigma_o] | '
            + ' | '.join(conditions) + ' |', '|---|---|---:|---:|' + '---:|' * len(conditions)]

    def row(label, run, inside, farthest, pooled):
        return (f'| {label} | {run} | {inside} | {farthest:.1f} | '
                + ' | '.join(rate_text(pooled.get(m)) for m in conditions) + ' |')

    sigma = results['spacing']['sigma_o']
    for d in draws:
        rows.append(row(f'seed {d["held_out_seed"]} (retired)', f'`{d["commit"]}`, {d["date"]}',
                        d['inside'], d['farthest_sigma'], d['pooled_inside']))
    rows.append(row(f'seed {results["meta"].get("held_out_seed", 23)} (this run)',
                    f'`{results["meta"]["commit"]}`', len(current['inside_objects']),
                    max(r['nearest_distance'] for r in current['objects'].values()) / sigma,
                    current['pooled_inside']))
    return '\n'.join(rows) + '\n'


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the study (exit 0, or 2 on bad arguments)."""
    from pegflex_lab import evaluation
    from pegflex_model import study
    from pegflex_lab.experiments import Density
    from pegflex_lab.paper_report import commit, machine
    from pegflex_lab.task import task as task_setting
    args = build_parser().parse_args(argv)
    if args.render:
        return render_again(args)
    if args.jobs < 1 or (args.trials is not None and args.trials < 1) or \
            (args.learn is not None and args.learn < 0):
        print('study: --jobs and --trials must be >= 1, --learn >= 0', file=sys.stderr)
        return 2
    try:
        task = task_setting(args.task)
    except ValueError as exc:
        print(f'study: {exc}', file=sys.stderr)
        return 2
    truths = [t.strip() for t in args.truths.split(',') if t.strip()]
    if 'independent' not in truths or not set(truths) <= set(evaluation.TRUTHS):
        print(f'study: --truths must include independent and name only '
              f'{", ".join(evaluation.TRUTHS)}, got {args.truths!r}', file=sys.stderr)
        return 2
    start = time.monotonic()
    trials = args.trials or (3 if args.quick else 200)
    grid = 4 if args.quick else 20
    held = study.held_out_names()[:args.held_out or (2 if args.quick else None)]
    training = study.training_names()[:8 if args.quick else None]
    fem = args.fem or ('quick' if args.quick else 'fine')
    settings = evaluation.fem_settings(fem)
    cache = tempfile.mkdtemp(prefix='pegflex-study-') if args.quick else \
        os.path.expanduser(args.cache)
    os.makedirs(cache, exist_ok=True)
    log = print
    learn = args.learn if args.learn is not None else (4 if args.quick else 200)
    log(f'study: sweeping {len(training)} training objects ({grid}^3 cps, task {task.key})')
    store = sweep_density(training, grid, cache, args.jobs, task.key)
    density = Density.load(store)
    # the held-out objects are read from mesh files (with their sidecars), as a user's are
    meshes = study.write_meshes(os.path.join(cache, 'held-out-meshes'), held)
    log('study: the independent truth on the paper strips and the held-out objects')
    results: Dict[str, Any] = {'spacing': catalogue_spacing(density),
                               'table2': fem_table2(settings),
                               'gap': model_form_gap(meshes, settings, args.jobs, task.key)}
    real = None
    if learn:
        log(f'study: two-step, {learn} cps per training object on the independent truth')
        real = two_step_density(density, training, cache, learn, args.seed, fem, task.key,
                                args.jobs)
        results['two_step'] = two_step_summary(real)
    for truth in truths:
        log(f'study: {len(held)} held-out objects x {trials} trials on the {truth} truth')
        results[truth] = evaluation.run(meshes, store, trials, truth, args.seed,
                                        real if truth == 'independent' else None, args.jobs,
                                        None, True, None, fem, task.key)
    results['meta'] = {
        'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
        'machine': machine(), 'commit': commit() or '-', 'seed': args.seed, 'grid': grid,
        'task': task.key, 'task_name': task.name, 'learn': learn,
        'held_out_seed': study.HELD_OUT_SEED,
        'quick': args.quick, 'seconds': time.monotonic() - start,
        'fem': _fem_text(settings),
        'command': 'ros2run pegflex_lab study ' + ' '.join(
            argv if argv is not None else sys.argv[1:])}
    page, data = outputs(args.out, task.key)
    os.makedirs(os.path.dirname(data), exist_ok=True)
    results['retired'] = retired_draws(data)
    with open(data, 'w') as f:
        json.dump(results, f, indent=1)
    with open(page, 'w') as f:
        f.write(render(results))
    log(f'study: wrote {page} in '
        f'{results["meta"]["seconds"]:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
