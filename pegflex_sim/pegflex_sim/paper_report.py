# SPDX-License-Identifier: Apache-2.0
"""
``report``: regenerate the reproduction of the paper and the transfer experiments (docs/).

One command writes ``<out>/report.md`` with its figures (PNG) in ``<out>/report/`` and every
number in ``<out>/report/results.json``, from data, never by hand:

- Table 2 (maximum deflection of the paper's strips, every beam model, beside the paper);
- Table 1 (the exhaustive sweep of the paper's strips, beside the paper) and the Fig. 7 point
  clouds of successful control points;
- success against object length on the stand-in for the real cell (learned cp vs the straight
  line), and which of the stand-in's errors hurts how much;
- two-step learning (sim -> real) per training object and against a systematic error of E;
- transfer to objects the density never saw (catalogue objects and mesh files with a varying
  section), against the straight line and the nearest training object's best cp;
- closing the loop: a camera's view of the sag corrects E and the grasp offset before inserting;
- the transfer headline (inside the training range: learned and camera-corrected cp) judged
  by the dynamic pybullet chain, its clamp driven along the plan, on the first draws of the
  same stream, beside the quasi-static outcome of those draws;
- the benchmark tables of ``docs/benchmarks/`` (each written by its own script, with its date).

``report --quick --out /tmp/r`` runs every part on a small grid and few trials (CI does); the
default sizes give at least 200 trials per compared condition (quasi-static) and
``--dynamic-trials`` (default :data:`DYNAMIC_TRIALS`) dynamic draws per object and cp.
``--seed`` fixes every draw.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import datetime
import glob
import json
import math
import os
import platform
import subprocess
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

TRAINING = ('strip_40', 'strip_60', 'strip_80')
#: Catalogue objects never learned on (other lengths, thickness, stiffness, varying sections).
UNSEEN_CATALOGUE = ('strip_50', 'strip_70', 'strip_100', 'strip_80_thick', 'strip_80_stiff',
                    'strip_60_rigid', 'strip_80_tapered', 'strip_80_notched', 'strip_80_holed')
#: Strips by length for the success-against-length figure.
LENGTHS = ('strip_40', 'strip_50', 'strip_60', 'strip_70', 'strip_80', 'strip_100')
#: Work units the transfer experiment is cut into.
TRANSFER_PARTS = 4
#: Systematic E errors of the cell for the two-step and closed-loop sweeps.
BIASES = (-0.2, -0.1, 0.0, 0.1, 0.2)
#: Dynamic draws per unseen object inside the training range and per cp (learned, camera):
#: 1 to 1.5 s each at 6 links (10 objects: 600 trials, ~6 min of the full report with
#: --jobs 2 on 2 cores, which took 12.5 min in all).
DYNAMIC_TRIALS = 30


def share_dir(*parts: str) -> str:
    """Return a path in this package's share directory (or the source tree)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        base = get_package_share_directory('pegflex_sim')
    except Exception:  # noqa: B902 - not installed: the source tree
        base = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
    path = os.path.join(base, *parts)
    if not os.path.exists(path):
        path = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', *parts)
    return os.path.normpath(path)


def default_dataset() -> str:
    """Return the shipped simulation dataset (pegflex_learning's data/paper_strips.npz)."""
    from pegflex_learning.shipped import dataset_path
    return dataset_path()


def mesh_files() -> List[str]:
    """Return the shipped mesh files of unseen objects with a varying section."""
    return sorted(glob.glob(os.path.join(share_dir('data', 'meshes'), '*.stl')))


class Sizes:
    """How many trials and how fine a grid each part uses."""

    def __init__(self, quick: bool, dynamic: Optional[int] = None) -> None:
        self.quick = quick
        self.grid = 6 if quick else 20              # Table 1 cps per axis
        self.trials = 12 if quick else 200          # paired trials per condition
        self.learn = 12 if quick else 200           # two-step: real trials per object
        self.biases = (0.2,) if quick else BIASES
        if dynamic is None:                          # dynamic draws per object and cp
            dynamic = 2 if quick else DYNAMIC_TRIALS
        self.dynamic = int(dynamic)
        self.dynamic_links = 4 if quick else 6
        self.lengths = ('strip_40', 'strip_80') if quick else LENGTHS
        self.unseen = ('strip_70',) if quick else UNSEEN_CATALOGUE


# --- the parts (each runs in a worker process and returns JSON-able data) -------------------

def part_table2() -> Dict[str, Any]:
    """Return Table 2 rows (pegflex_model.validate)."""
    from pegflex_model.validate import rows
    return {'rows': rows()}


def part_table1(grid: int) -> Dict[str, Any]:
    """Run the sweep of the paper's strips; return its summaries and the cp clouds."""
    from pegflex_sim.sweep import sweep
    import tempfile
    with tempfile.TemporaryDirectory() as state:
        results = sweep(list(TRAINING), grid, state=state, jobs=1, progress=False,
                        log=lambda _: None)
    return {'grid': grid, 'summary': {n: r['summary'] for n, r in results.items()},
            'cps': {n: r['cps'].tolist() for n, r in results.items()},
            'success': {n: r['success'].tolist() for n, r in results.items()},
            'clearance': {n: r['clearance'].tolist() for n, r in results.items()}}


def _density(dataset: str) -> Any:
    from pegflex_sim.experiments import Density
    return Density.load(dataset, objects=TRAINING)


def _geometry() -> Any:
    from pegflex_common.cell_geometry import load
    return load()


def part_transfer(dataset: str, names: Sequence[str], n: int, seed: int) -> Dict[str, Any]:
    """Run the transfer experiment on some objects."""
    from pegflex_sim.experiments import Camera, transfer
    return transfer(_density(dataset), names, _geometry(), n=n, seed=seed, camera=Camera())


def part_two_step(dataset: str, names: Sequence[str], learn: int, n: int, seed: int,
                  bias: Optional[float]) -> Dict[str, Any]:
    """Run two-step learning (biases drawn per object when ``bias`` is None)."""
    from pegflex_sim.experiments import two_step
    return two_step(_density(dataset), names, _geometry(), learn=learn, evaluate=n, seed=seed,
                    bias=bias)


def part_closed_loop(dataset: str, names: Sequence[str], n: int, seed: int,
                     bias: Optional[float]) -> Dict[str, Any]:
    """Run the closed-loop comparison."""
    from pegflex_sim.experiments import closed_loop
    return closed_loop(_density(dataset), names, _geometry(), n=n, seed=seed, bias=bias)


def part_sensitivity(dataset: str, name: str, n: int, seed: int) -> Dict[str, Any]:
    """Run the per-error sensitivity of one object."""
    from pegflex_sim.experiments import sensitivity
    return sensitivity(_density(dataset), name, _geometry(), n=n, seed=seed)


def part_dynamic(dataset: str, names: Sequence[str], n: int, links: int, seed: int
                 ) -> Dict[str, Any]:
    """Judge the transfer's learned and camera cps on the dynamic stand-in (inside objects)."""
    from pegflex_sim.experiments import Camera, dynamic_transfer
    return dynamic_transfer(_density(dataset), names, _geometry(), n=n, links=links, seed=seed,
                            camera=Camera())


# --- running -------------------------------------------------------------------------------

def jobs(sizes: Sizes, dataset: str, seed: int) -> List[Tuple[str, Callable, tuple]]:
    """Return the report's work as (key, function, args), largest first."""
    unseen = list(sizes.unseen) + mesh_files()[:2 if sizes.quick else None]
    work: List[Tuple[str, Callable, tuple]] = []
    for name in unseen:  # one object each: the objects outside the range return at once
        work.append((f'dynamic/{os.path.splitext(os.path.basename(name))[0]}', part_dynamic,
                     (dataset, [name], sizes.dynamic, sizes.dynamic_links, seed)))
    for i in range(TRANSFER_PARTS):  # balanced over the workers
        work.append((f'transfer/{i}', part_transfer,
                     (dataset, unseen[i::TRANSFER_PARTS], sizes.trials, seed)))
    work.append(('lengths', part_transfer, (dataset, list(sizes.lengths), sizes.trials, seed)))
    for bias in sizes.biases:
        work.append((f'closed_loop/bias{bias:+.2f}', part_closed_loop,
                     (dataset, ['strip_80'], sizes.trials, seed, bias)))
    work.append(('closed_loop/objects', part_closed_loop,
                 (dataset, ['strip_60', 'strip_70'] if not sizes.quick else ['strip_60'],
                  sizes.trials, seed, None)))
    work.append(('two_step/objects', part_two_step,
                 (dataset, list(TRAINING), sizes.learn, sizes.trials, seed, None)))
    for bias in sizes.biases:
        work.append((f'two_step/bias{bias:+.2f}', part_two_step,
                     (dataset, ['strip_80'], sizes.learn, sizes.trials, seed, bias)))
    work.append(('sensitivity', part_sensitivity, (dataset, 'strip_80', sizes.trials, seed)))
    work.append(('table1', part_table1, (sizes.grid,)))
    work.append(('table2', part_table2, ()))
    return work


def run(work: List[Tuple[str, Callable, tuple]], processes: int,
        log: Callable[[str], None] = print) -> Dict[str, Any]:
    """Run every part (in worker processes when ``processes`` > 1); return {key: result}."""
    results: Dict[str, Any] = {}
    start = time.monotonic()
    if processes <= 1:
        for key, fn, args in work:
            results[key] = fn(*args)
            log(f'report: {key} done ({time.monotonic() - start:.0f} s)')
        return results
    with ProcessPoolExecutor(max_workers=processes) as pool:
        futures = {key: pool.submit(fn, *args) for key, fn, args in work}
        for key, future in futures.items():
            results[key] = future.result()
            log(f'report: {key} done ({time.monotonic() - start:.0f} s)')
    return results


# --- writing ---------------------------------------------------------------------------------

def machine() -> str:
    """Return the machine in one line (CPU model, cores, OS, Python)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                if line.startswith('model name'):
                    cpu = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return (f'{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, '
            f'Python {platform.python_version()}, numpy {np.__version__}')


def commit() -> str:
    """Return the workspace's git commit, or '' outside a checkout."""
    try:
        return subprocess.run(['git', 'describe', '--always', '--dirty'], capture_output=True,
                              text=True, timeout=5, check=False).stdout.strip()
    except OSError:
        return ''


def pct(rate: Dict[str, float]) -> str:
    """Return a rate dict as '97.5 % [94.3, 98.9]'."""
    return f'{100 * rate["rate"]:.1f} % [{100 * rate["low"]:.1f}, {100 * rate["high"]:.1f}]'


def mm(value_m: float, half_m: Optional[float] = None) -> str:
    """Return metres as millimetres (with a +- half width)."""
    if value_m is None or not math.isfinite(value_m):
        return '-'
    if half_m is None or not math.isfinite(half_m):
        return f'{1e3 * value_m:.2f}'
    return f'{1e3 * value_m:.2f} +- {1e3 * half_m:.2f}'


def merged_transfer(results: Dict[str, Any], keys: Sequence[str]) -> Dict[str, Any]:
    """Return the objects of several transfer parts as one dict."""
    out: Dict[str, Any] = {}
    for key in keys:
        out.update(results[key]['objects'])
    return out


def merged_dynamic(results: Dict[str, Any]) -> Dict[str, Any]:
    """Return the objects of every dynamic part as one dict."""
    out: Dict[str, Any] = {}
    for key in sorted(k for k in results if k.startswith('dynamic/')):
        out.update(results[key]['objects'])
    return out


def dynamic_n(results: Dict[str, Any]) -> int:
    """Return the dynamic draws per object of a run (0 without dynamic parts)."""
    return next((int(results[k]['n']) for k in results if k.startswith('dynamic/')), 0)


def pool(objects: Sequence[Dict[str, Any]], method: str) -> Tuple[int, int, int]:
    """Return (dynamic successes, trials, quasi-static successes) of a method, pooled."""
    k = sum(v['rates'][method]['successes'] for v in objects)
    n = sum(v['rates'][method]['n'] for v in objects)
    return k, n, sum(v['static'][method]['successes'] for v in objects)


def _bars(rates: Sequence[Dict[str, float]]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return rates [%] and their lower / upper error bar lengths."""
    r = np.array([q['rate'] for q in rates]) * 100
    lo = np.maximum(r - np.array([q['low'] for q in rates]) * 100, 0.0)
    hi = np.maximum(np.array([q['high'] for q in rates]) * 100 - r, 0.0)
    return r, lo, hi


def _save_rates(fig: Any, ax: Any, path: str, xlabel: str, ylabel: str) -> None:
    """Label a success-rate plot (0..100 %), write it as PNG and close it."""
    import matplotlib.pyplot as plt
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(-5, 105)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_lengths(path: str, lengths: Dict[str, Any]) -> None:
    """Write success rate (Wilson interval) against free length: learned, camera, straight."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    items = sorted(lengths.items(), key=lambda kv: kv[1]['free_length_m'])
    x = np.array([v['free_length_m'] * 1e3 for _, v in items])
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for method, style in (('learned', 'o-'), ('camera', '^-'), ('straight', 's--')):
        rates = [v['rates'][method] for _, v in items if method in v['rates']]
        xs = [xv for xv, (_, v) in zip(x, items) if method in v['rates']]
        if not rates:
            continue
        r, lo, hi = _bars(rates)
        ax.errorbar(xs, r, yerr=[lo, hi], fmt=style, capsize=3, label=method)
    for xv, (name, v) in zip(x, items):
        ax.annotate(name.replace('strip_', ''), (xv, 2), fontsize=7, ha='center')
    _save_rates(fig, ax, path, 'free length [mm]', 'success on the stand-in [%] (95 % Wilson)')


def plot_bias(path: str, results: Dict[str, Any], biases: Sequence[float]) -> None:
    """Write success against the systematic E error: sim density, two-step, camera."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    series = (('sim density', 'two_step', 'before', 'o-'),
              ('two-step (real density)', 'two_step', 'after', 's-'),
              ('camera correction', 'closed_loop', 'with', '^-'))
    for label, part, field, style in series:
        rates = []
        for bias in biases:
            objects = results[f'{part}/bias{bias:+.2f}']['objects']
            rates.append(next(iter(objects.values()))[field])
        r, lo, hi = _bars(rates)
        ax.errorbar(np.array(biases) * 100, r, yerr=[lo, hi], fmt=style, capsize=3,
                    label=label)
    _save_rates(fig, ax, path, "systematic error of the strip's E in the cell [%]",
                'strip_80 success on the stand-in [%]')


def run_meta(argv: Sequence[str], seed: int, quick: bool, seconds: float, dataset: str
             ) -> Dict[str, Any]:
    """Return what a run was (stored in results.json, printed at the top of the page)."""
    return {'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
            'machine': machine(), 'commit': commit() or '-', 'seconds': seconds,
            'argv': list(argv), 'seed': seed, 'quick': quick, 'dataset': dataset}


def write(out: str, results: Dict[str, Any], meta: Dict[str, Any],
          bench_dir: str = 'docs/benchmarks') -> str:
    """
    Write report.md, the PNGs and results.json under ``out``; return the page's path.

    Results read back from results.json (``--render``) hold no Fig. 7 clouds: the PNG of the
    run stays as it is.
    """
    from pegflex_sim.report import markdown_table, notes, plot_fig7
    from pegflex_sim.standin import Perturbation
    sizes = Sizes(bool(meta['quick']))
    seed, dataset = int(meta['seed']), str(meta['dataset'])
    figures = os.path.join(out, 'report')
    os.makedirs(figures, exist_ok=True)
    t1 = results['table1']
    if 'cps' in t1:
        plot_fig7(os.path.join(figures, 'fig7.png'),
                  {n: np.array(v) for n, v in t1['cps'].items()},
                  {n: np.array(v) for n, v in t1['success'].items()},
                  {n: np.array(v) for n, v in t1['clearance'].items()},
                  f'successful control points ({t1["grid"]}^3 grid)')
    lengths = results['lengths']['objects']
    plot_lengths(os.path.join(figures, 'success_vs_length.png'), lengths)
    plot_bias(os.path.join(figures, 'systematic_e.png'), results, sizes.biases)
    slim = {k: v for k, v in results.items() if k != 'table1'}
    slim['table1'] = {'grid': t1['grid'], 'summary': t1['summary']}
    slim['meta'] = meta
    with open(os.path.join(figures, 'results.json'), 'w') as f:
        json.dump(slim, f, indent=1, default=float)

    lines: List[str] = []
    add = lines.append
    add('# pegflex: the paper reproduced, and learning that transfers')
    add('')
    add(f'Generated {meta["date"]} on {meta["machine"]}, commit `{meta["commit"]}`, in '
        f'{meta["seconds"]:.0f} s by (from the workspace root, after '
        '`source install/setup.bash`):')
    add('')
    add('```bash')
    add('ros2run pegflex_sim report ' + ' '.join(meta['argv']))
    add('```')
    add('')
    quick = 'QUICK run (small grid, few trials): not for conclusions; ' if sizes.quick else ''
    add(f'Seed {seed}; {quick}'
        f'{sizes.trials} paired trials per condition; success rates with 95 % Wilson '
        'intervals, mean minimal clearance (0 on contact) with its 95 % normal interval. '
        f'Simulation density: `{os.path.basename(dataset)}` (the sweep of '
        f'{", ".join(TRAINING)}). Every figure here is written by this command; nothing is '
        'edited by hand.')
    add('')
    # Table 2
    add("## Table 2: maximum deflection of the paper's strips [mm]")
    add('')
    from pegflex_model.constants import MODELS as models
    add("| strip | E [MPa] | measured (paper) | paper's model | pegflex (auto) | " +
        ' | '.join(models) + ' |')
    add('|---|---:|---:|---:|---:|' + '---:|' * len(models))
    for r in results['table2']['rows']:
        measured = '-' if r['measured_mm'] is None else f'{r["measured_mm"]:.2f}'
        add(f'| {r["length_mm"]} mm | {r["youngs_mpa"]:.1f} | {measured} | '
            f'{r["paper_mm"]:.2f} | {r["default_mm"]:.2f} | ' +
            ' | '.join(f'{r[m + "_mm"]:.2f}' for m in models) + ' |')
    add('')
    from pegflex_model.constants import DEFAULT_GRASP_DEPTH
    add(f'Calibrated: the jaws hold {1e3 * DEFAULT_GRASP_DEPTH:.1f} mm of every strip, the grasp '
        "depth at which `auto` matches the 80 mm strip's measured mean "
        '(`ros2run pegflex_model validate --calibrate`); the 40 and 60 mm rows are predictions '
        'of that one calibration, the 80 mm row at 3.6 MPa is its fit.')
    add('')
    # Table 1
    add(f'## Table 1: exhaustive sweep ({t1["grid"]}^3 control points per strip)')
    add('')
    add(markdown_table(t1['summary']))
    add('')
    add(notes(t1['summary']))
    add('')
    add('![Fig. 7](report/fig7.png)')
    add('')
    # the stand-in
    p = Perturbation()
    add('## The stand-in for the real cell')
    add('')
    add('`pegflex_sim.standin`: the cell plans with its model of the object (the scanned mesh at '
        'the nominal grasp, the catalogue material, the nominal plate) and executes on a truth '
        f"that differs: {p.describe()}. E's systematic part is drawn once per object and seed "
        "(the cell's batch of silicone); the rest per trial. Every table is judged "
        "quasi-statically (the true static shape at every pose, the sweep's success rule) "
        'except the transfer headline, which is given twice: quasi-static over all draws and '
        'dynamic (the pybullet spring chain, its clamp driven along the plan) over the first '
        'draws of the same stream (marked *dynamic*; details in the last section).')
    add('')
    sens = results['sensitivity']
    add(f'Which error hurts: {sens["object"]}\'s learned cp (its systematic E error here '
        f'{100 * sens["bias"]:+.1f} %), each error alone and all together (the systematic error '
        'alone is one deterministic trial):')
    add('')
    add('| error | success | mean clearance [mm] |')
    add('|---|---:|---:|')
    for label, rate in sens['rates'].items():
        add(f'| {label} | {pct(rate)} | {mm(rate["clearance_m"], rate["clearance_half_m"])} |')
    add('')
    # success vs length
    add('## Success against object length (stand-in)')
    add('')
    add('| object | free length [mm] | E error | learned | camera | straight | sim clearance '
        'of the learned cp [mm] | stand-in clearance, all trials [mm] | stand-in clearance, '
        'successes [mm] |')
    add('|---|---:|---:|---:|---:|---:|---:|---:|---:|')
    for name, v in sorted(lengths.items(), key=lambda kv: kv[1]['free_length_m']):
        r = v['rates']
        camera = pct(r['camera']) if 'camera' in r else '-'
        if 'learned' not in r:
            add(f'| {name} | {1e3 * v["free_length_m"]:.1f} | {100 * v["bias"]:+.1f} % | '
                f'refused | {camera} | {pct(r["straight"])} | - | - | - |')
            continue
        learned = r['learned']
        add(f'| {name} | {1e3 * v["free_length_m"]:.1f} | {100 * v["bias"]:+.1f} % | '
            f'{pct(learned)} | {camera} | {pct(r["straight"])} | '
            f'{mm(v["sim"]["learned"]["clearance_m"])} | '
            f'{mm(learned["clearance_m"], learned["clearance_half_m"])} | '
            f'{mm(learned.get("success_clearance_m", float("nan")))} |')
    add('')
    add('The paper measured about 1 mm of clearance by hand for the 80 mm strip on its real '
        'setup, lower than its simulation (Table 1) led it to expect, and blamed alignment '
        "errors and the 80 mm strip's larger modelling error. Compare the simulation's "
        "clearance of the learned cp with the stand-in's (over all trials, failures counted as "
        '0, and over the successes only).')
    add('')
    add('![success vs length](report/success_vs_length.png)')
    add('')
    # two-step
    two = results['two_step/objects']
    add('## Two-step learning (paper 3.3.3)')
    add('')
    add(f'Per training object: {two["learn"]} cps sampled from the simulation density, each tried '
        'once on the stand-in (its own draw) and stored as a `real` experience; the real density '
        f'is built from those ({two["real_particles"]} successes of {two["real_experiences"]}). '
        f"Before = the simulation density's argmax, after = the real density's, on the same "
        f'{two["evaluate"]} fresh draws. The real particles are the sampled cps that succeeded, '
        'weighted by their clearance as in eq. 14, with no importance weight: they were drawn '
        'from the simulation density q, so the real density is q times the clearance-weighted '
        "success on the stand-in, and the simulation's knowledge acts as a prior. A 1/q weight "
        "would estimate the stand-in's success alone, at the price of putting most of the "
        "weight on the few samples far from q's mode (a high-variance estimate from "
        f'{two["learn"]} samples per object); not tried here.')
    add('')
    add('| object | E error | sampled cps on the stand-in | before | after | sim clearance '
        'before [mm] | stand-in clearance before [mm] | after [mm] |')
    add('|---|---:|---:|---:|---:|---:|---:|---:|')
    for name, v in two['objects'].items():
        add(f'| {name} | {100 * v["bias"]:+.1f} % | {pct(v["sampled"])} | {pct(v["before"])} | '
            f'{pct(v["after"])} | {mm(v["sim_clearance_before_m"])} | '
            f'{mm(v["before"]["clearance_m"], v["before"]["clearance_half_m"])} | '
            f'{mm(v["after"]["clearance_m"], v["after"]["clearance_half_m"])} |')
    add('')
    add('Against a systematic error of E (strip_80; the same sizes, one cell per error):')
    add('')
    add('| E error | sim density | two-step | camera correction | uncorrected (camera run) |')
    add('|---:|---:|---:|---:|---:|')
    for bias in sizes.biases:
        t = next(iter(results[f'two_step/bias{bias:+.2f}']['objects'].values()))
        c = next(iter(results[f'closed_loop/bias{bias:+.2f}']['objects'].values()))
        add(f'| {100 * bias:+.0f} % | {pct(t["before"])} | {pct(t["after"])} | '
            f'{pct(c["with"])} | {pct(c["without"])} |')
    add('')
    add('![systematic E error](report/systematic_e.png)')
    add('')
    # transfer
    unseen = merged_transfer(results, [f'transfer/{i}' for i in range(TRANSFER_PARTS)])
    tr = results['transfer/0']
    add('## Transfer to objects never learned on')
    add('')
    add(f'Learned on {", ".join(tr["training"])} only. Inside = the object\'s features lie '
        f'within sigma_o = {tr["sigma_o"]} of the training objects\' per-feature range. '
        "Learned = the density's argmax at the object's features; straight = cp (0.5, 0.5, "
        "0.5); nearest = the argmax at the nearest training object's features (its best cp); "
        "camera = the learned cp after the camera's correction of the model (closing the "
        f'loop, below). {tr["n"]} paired trials per object.')
    add('')
    add('| object | from | free length [mm] | inside | nearest | learned | straight | '
        "nearest's cp | camera |")
    add('|---|---|---:|---|---|---:|---:|---:|---:|')
    pooled: Dict[str, List[int]] = {'learned': [0, 0], 'camera': [0, 0]}
    for name, v in unseen.items():
        r = v['rates']
        source = 'mesh file' if v['source'] not in ('', 'catalogue') else 'catalogue'
        learned = pct(r['learned']) if 'learned' in r else f'refused ({v["refused"]})'
        for method, counts in pooled.items():
            if v['inside'] and method in r:
                counts[0] += r[method]['successes']
                counts[1] += r[method]['n']
        camera = pct(r['camera']) if 'camera' in r else '-'
        add(f'| {name} | {source} | {1e3 * v["free_length_m"]:.1f} | '
            f'{"yes" if v["inside"] else "no"} ({v["outside_distance"]:.3f}) | {v["nearest"]} | '
            f'{learned} | {pct(r["straight"])} | {pct(r["nearest"])} | {camera} |')
    add('')
    from pegflex_sim.experiments import wilson
    dynamic = merged_dynamic(results)
    inside = [v for v in dynamic.values() if v['inside'] and 'rates' in v]
    for method, (k, n) in pooled.items():
        if n:
            lo, hi = wilson(k, n)
            add(f'- Inside the training range, {method}, quasi-static ({tr["n"]} draws per '
                f'object): {k}/{n} = {100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] of the '
                'trials succeed (goal of issue #8: >= 95 %).')
        dk, dn, sk = pool(inside, method)
        if dn:
            lo, hi = wilson(dk, dn)
            add(f'- Inside the training range, {method}, *dynamic* ({dynamic_n(results)} draws '
                f'per object, the first of the same stream): {dk}/{dn} = {100 * dk / dn:.1f} % '
                f'[{100 * lo:.1f}, {100 * hi:.1f}] of the trials succeed (goal of issue #8: '
                f'>= 95 %); the same draws quasi-statically: {sk}/{dn} = {100 * sk / dn:.1f} %.')
    add('')
    add("Every interval is conditional on the objects' drawn systematic E errors (one cell, "
        'one seed): the pooled figure treats the trials as independent, which they are only '
        'given those errors; the per-object rows show the spread. With three training objects '
        'further apart in feature space than sigma_o, the learned cp of an unseen object is '
        "that of its nearest training object (the learned and nearest's-cp columns agree), so "
        'the baseline comparison shows what the features buy: the choice of that neighbour.')
    add('')
    # closed loop
    loop = results['closed_loop/objects']
    add("## Closing the loop (the paper's future work, section 5)")
    add('')
    add(f'A side camera sees {loop["camera"]["points"]} points of the grasped centreline '
        f'(the truth plus {1e3 * loop["camera"]["noise_m"]:.1f} mm noise per coordinate) with the '
        'gripper level; the cell fits the effective E and the grasp offset to them (least '
        'squares), remodels the object (features, P0, P1), queries its cp and inserts. The '
        'clamp angle error is not fitted (the effective E absorbs part of it).')
    add('')
    add('| object | E error | without | with | tip error without [mm] | with [mm] |')
    add('|---|---:|---:|---:|---:|---:|')
    rows = dict(loop['objects'])
    for bias in sizes.biases:
        for name, v in results[f'closed_loop/bias{bias:+.2f}']['objects'].items():
            rows[f'{name} (E {100 * bias:+.0f} %)'] = v
    for name, v in rows.items():
        add(f'| {name} | {100 * v["bias"]:+.1f} % | {pct(v["without"])} | {pct(v["with"])} | '
            f'{mm(v["tip_error_before_m"])} | {mm(v["tip_error_after_m"])} |')
    add('')
    # dynamic
    add('## The dynamic chain: the transfer headline on the dynamic stand-in')
    add('')
    seconds = [v['seconds'] for v in inside if math.isfinite(v['seconds'])]
    links = next((results[k]['links'] for k in results if k.startswith('dynamic/')), 0)
    add(f'The objects inside the training range, {dynamic_n(results)} draws each (the first '
        'draws of the EVALUATION stream and the first camera views: the first trials of the '
        'transfer table, so every dynamic trial has its quasi-static twin), judged by the '
        f'dynamic pybullet chain: {links} spring joints with the true section, E and clamp '
        'angle, integrated under gravity with damping; the root stub is a floating body held '
        'by a fixed constraint whose pivot and orientation follow the timed plan (its cubic '
        "Hermite interpolation, every time step), so the clamp's accelerations load the "
        'chain; it settles at P0, then follows the plan, and a trial ends at the first '
        'contact, as in the sweep. Learned = planned from the nominal model; camera = the cp '
        'and plan of the camera-corrected model.')
    add('')
    add('| object | learned, dynamic | learned, quasi-static (same draws) | agree | '
        'camera, dynamic | camera, quasi-static (same draws) | agree |')
    add('|---|---:|---:|---:|---:|---:|---:|')
    for name, v in dynamic.items():
        if not v['inside'] or 'rates' not in v:
            continue
        r, q, a = v['rates'], v['static'], v['agree']
        n = r['learned']['n']
        add(f'| {name} | {pct(r["learned"])} | {pct(q["learned"])} | {a["learned"]}/{n} | '
            f'{pct(r["camera"])} | {pct(q["camera"])} | {a["camera"]}/{n} |')
    add('')
    agree = sum(v['agree'][m] for v in inside for m in ('learned', 'camera'))
    total = sum(v['rates'][m]['n'] for v in inside for m in ('learned', 'camera'))
    diff = [abs(d - c) for v in inside for t in v['trials'].values()
            for ok_d, d, ok_q, c in zip(t['dynamic_success'], t['dynamic_clearance_m'],
                                        t['static_success'], t['static_clearance_m'])
            if ok_d and ok_q]
    if total:
        add(f'The outcome agrees in {agree}/{total} trials; where both succeed the minimal '
            f'clearances differ by {mm(float(np.mean(diff))) if diff else "-"} mm on average '
            f'(largest {mm(float(np.max(diff))) if diff else "-"} mm). A dynamic trial took '
            f'{np.mean(seconds):.2f} s on average in this run (its own plan, settling and '
            'integration; the explicit springs need a time step that shrinks with the square '
            'of the link length), against milliseconds quasi-statically: hence hundreds of '
            'quasi-static draws per object and a few dozen dynamic ones. The corner distances '
            'of the dynamic box shapes read up to 0.4 mm large (pybullet margins), which bounds '
            'the clearances this comparison can resolve.')
        split = [(ok_d, d if ok_d else c) for v in inside for t in v['trials'].values()
                 for ok_d, d, ok_q, c in zip(t['dynamic_success'], t['dynamic_clearance_m'],
                                             t['static_success'], t['static_clearance_m'])
                 if ok_d != ok_q]
        only = [c for ok_d, c in split if ok_d]
        if split:
            add('')
            add(f'Of the {len(split)} disagreements, the dynamic chain succeeds where the '
                f'quasi-static stand-in touches the plate in {len(only)}, with a minimal '
                f'clearance of {mm(float(np.median(only))) if only else "-"} mm in the median '
                f'(largest {mm(float(np.max(only))) if only else "-"} mm): near-grazing '
                f'passes, which the {links}-link box chain (its corner margins, a hole or notch '
                'smeared over one link) resolves less finely than the 20-link quasi-static '
                'chain; they are no evidence that the dynamics help (the cause is not '
                'established).')
    add('')
    # benchmarks
    add('## Benchmarks')
    add('')
    add('Each table below is written by its own script (command, date and machine in it), '
        'collected here as it stands in `docs/benchmarks/`.')
    add('')
    for path in sorted(glob.glob(os.path.join(bench_dir, '*.md'))):
        with open(path) as f:
            text = f.read().strip().splitlines()
        title = text[0].lstrip('# ') if text else os.path.basename(path)
        link = os.path.relpath(path, out)
        add(f'### {title} ([{os.path.basename(path)}]({link}))')
        add('')
        lines.extend(line.replace('# ', '#### ', 1) if line.startswith('#') else line
                     for line in text[1:])
        add('')
    page = os.path.join(out, 'report.md')
    with open(page, 'w') as f:
        f.write('\n'.join(lines) + '\n')
    return page


def build_parser() -> argparse.ArgumentParser:
    """Return the command line of ``report``."""
    parser = argparse.ArgumentParser(prog='report', description='Regenerate docs/report.md: '
                                     'Tables 1 and 2, Fig. 7, the stand-in, two-step learning, '
                                     'transfer, closed loop and the benchmark tables.')
    parser.add_argument('--out', default='docs', help='output folder (default docs)')
    parser.add_argument('--dataset', default='', help='simulation dataset (npz/CSV/sqlite; '
                        'default: pegflex_learning data/paper_strips.npz)')
    parser.add_argument('--seed', type=int, default=0, help='seed of every draw (default 0)')
    parser.add_argument('--quick', action='store_true',
                        help='small grid and few trials: checks the code paths (CI)')
    parser.add_argument('--jobs', type=int, default=0, help='worker processes (0 = all cores)')
    parser.add_argument('--dynamic-trials', type=int, default=None, metavar='N',
                        help='dynamic draws per unseen object inside the training range and per '
                        f'cp (default {DYNAMIC_TRIALS}, --quick 2)')
    parser.add_argument('--render', action='store_true',
                        help='rewrite the page from <out>/report/results.json (no experiments): '
                        'e.g. after a benchmark table changed')
    parser.add_argument('--benchmarks', default='docs/benchmarks',
                        help='folder of the benchmark tables to collect (default '
                        'docs/benchmarks)')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``report``: exit 0 with the page written, 2 on bad arguments."""
    args = build_parser().parse_args(argv)
    argv = list(sys.argv[1:] if argv is None else argv)
    if args.render:
        stored = os.path.join(args.out, 'report', 'results.json')
        if not os.path.exists(stored):
            print(f'report: --render needs {stored} (written by a run)', file=sys.stderr)
            return 2
        with open(stored) as f:
            results = json.load(f)
        page = write(args.out, results, results.pop('meta'), args.benchmarks)
        print(f'report: rewrote {page} from {stored}')
        return 0
    dataset = args.dataset or default_dataset()
    if not os.path.exists(dataset):
        print(f'report: dataset {dataset} does not exist (an npz/CSV export or a store)',
              file=sys.stderr)
        return 2
    if args.jobs < 0:
        print('report: --jobs must be >= 0', file=sys.stderr)
        return 2
    if args.dynamic_trials is not None and args.dynamic_trials < 1:
        print(f'report: --dynamic-trials must be an integer >= 1, got {args.dynamic_trials}',
              file=sys.stderr)
        return 2
    sizes = Sizes(args.quick, args.dynamic_trials)
    start = time.monotonic()
    results = run(jobs(sizes, dataset, args.seed), args.jobs or os.cpu_count() or 1,
                  log=lambda m: print(m, file=sys.stderr))
    meta = run_meta(argv, args.seed, args.quick, time.monotonic() - start, dataset)
    page = write(args.out, results, meta, args.benchmarks)
    print(f'report: wrote {page} and {os.path.join(args.out, "report")}/ '
          f'({time.monotonic() - start:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
