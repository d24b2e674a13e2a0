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

The page is ``paper_report_template.md`` (beside this module) filled in by :func:`write`: the
code computes every figure and table row, the template holds the prose.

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
import re
import string
import subprocess
import sys
import time
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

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
        base = get_package_share_directory('pegflex_lab')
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
    from pegflex_model.validate import leave_one_out, rows, worst_errors
    table = rows()
    return {'rows': table, 'worst_error_mm': worst_errors(table),
            'leave_one_out': leave_one_out()}


def part_table1(grid: int) -> Dict[str, Any]:
    """Run the sweep of the paper's strips; return its summaries and the cp clouds."""
    from pegflex_lab.sweep import sweep
    import tempfile
    with tempfile.TemporaryDirectory() as state:
        results = sweep(list(TRAINING), grid, state=state, jobs=1, progress=False,
                        log=lambda _: None)
    return {'grid': grid, 'summary': {n: r['summary'] for n, r in results.items()},
            'cps': {n: r['cps'].tolist() for n, r in results.items()},
            'success': {n: r['success'].tolist() for n, r in results.items()},
            'clearance': {n: r['clearance'].tolist() for n, r in results.items()}}


def _density(dataset: str) -> Any:
    from pegflex_lab.experiments import Density
    return Density.load(dataset, objects=TRAINING)


def _geometry() -> Any:
    from pegflex_common.cell_geometry import load
    return load()


def part_transfer(dataset: str, names: Sequence[str], n: int, seed: int) -> Dict[str, Any]:
    """Run the transfer experiment on some objects."""
    from pegflex_lab.experiments import Camera, transfer
    return transfer(_density(dataset), names, _geometry(), n=n, seed=seed, camera=Camera())


def part_two_step(dataset: str, names: Sequence[str], learn: int, n: int, seed: int,
                  bias: Optional[float]) -> Dict[str, Any]:
    """Run two-step learning (biases drawn per object when ``bias`` is None)."""
    from pegflex_lab.experiments import two_step
    return two_step(_density(dataset), names, _geometry(), learn=learn, evaluate=n, seed=seed,
                    bias=bias)


def part_closed_loop(dataset: str, names: Sequence[str], n: int, seed: int,
                     bias: Optional[float]) -> Dict[str, Any]:
    """Run the closed-loop comparison."""
    from pegflex_lab.experiments import closed_loop
    return closed_loop(_density(dataset), names, _geometry(), n=n, seed=seed, bias=bias)


def part_sensitivity(dataset: str, name: str, n: int, seed: int) -> Dict[str, Any]:
    """Run the per-error sensitivity of one object."""
    from pegflex_lab.experiments import sensitivity
    return sensitivity(_density(dataset), name, _geometry(), n=n, seed=seed)


def part_dynamic(dataset: str, names: Sequence[str], n: int, links: int, seed: int
                 ) -> Dict[str, Any]:
    """Judge the transfer's learned and camera cps on the dynamic stand-in (inside objects)."""
    from pegflex_lab.experiments import Camera, dynamic_transfer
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
    from pegflex_lab.report import markdown_table, notes, plot_fig7
    from pegflex_lab.standin import Perturbation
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

    values = _header(meta, sizes, seed, dataset)
    values.update(_table2(results['table2']['rows']))
    values.update(_table2_checks(results['table2']))
    values.update(grid=t1['grid'], table1=markdown_table(t1['summary']),
                  table1_notes=notes(t1['summary']), perturbation=Perturbation().describe())
    values.update(_standin(results, lengths, sizes))
    values.update(_transfer(results))
    values.update(_closed_loop(results, sizes))
    values.update(_dynamic(results))
    values['benchmarks'] = _benchmarks(bench_dir, out)
    values['learning'] = _learning(out)
    values['table1_sensitivity'] = _table1_sensitivity(out)
    page = os.path.join(out, 'report.md')
    with open(page, 'w') as f:
        f.write(render(values))
    return page


# --- the page: paper_report_template.md filled with the figures of a run --------------------

#: The page's template beside this module: the page, then snippets (each after a line
#: ``<!-- snippet: NAME -->``) for the sentences that are written only when their data exist.
TEMPLATE = 'paper_report_template.md'
_SNIPPET = re.compile(r'^<!-- snippet: (\w+) -->\n', re.MULTILINE)
#: What the paper measured by hand on its real setup: about 1 mm of clearance for its 80 mm
#: strip.
PAPER_REAL_CLEARANCE = {'length_mm': 80, 'clearance_mm': 1.0}
#: The goal of issue #8 for the transfer headline: at least 95 % of the trials succeed.
TRANSFER_GOAL = 0.95
#: [mm] how much too large the dynamic chain's corner distances can read: its box shapes'
#: corners are rounded by pybullet's margin (pegflex_sim.world.World.set_chain, exact=False).
DYNAMIC_CORNER_ERROR_MM = 0.4
_COUNTS = ('no', 'one', 'two', 'three', 'four', 'five', 'six', 'seven', 'eight', 'nine', 'ten')


def template() -> Tuple[str, Dict[str, str]]:
    """Return the page's template text and its snippets by name."""
    with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), TEMPLATE)) as f:
        parts = _SNIPPET.split(f.read())
    snippets = {name: text.strip('\n') for name, text in zip(parts[1::2], parts[2::2])}
    return parts[0].rstrip('\n') + '\n', snippets


def fill(text: str, values: Dict[str, Any]) -> str:
    """
    Substitute ``values`` into a template text (string.Template).

    A placeholder alone on its line whose value is empty leaves no line: an optional paragraph
    or the rows of a table without any.
    """
    text = re.sub(r'^\$\{(\w+)\}\n', lambda m: '' if values.get(m.group(1)) == '' else m.group(0),
                  text, flags=re.MULTILINE)
    return string.Template(text).substitute(values)


def render(values: Dict[str, Any]) -> str:
    """Return report.md: the template filled with ``values`` (snippets filled already)."""
    return fill(template()[0], values)


def snippet(name: str, **values: Any) -> str:
    """Return one of the template's snippets, filled."""
    return fill(template()[1][name], values)


def _count(n: int) -> str:
    return _COUNTS[n] if 0 <= n < len(_COUNTS) else str(n)


def _and(items: Iterable[Any]) -> str:
    words = [str(i) for i in items]
    return ', '.join(words[:-1]) + ' and ' + words[-1] if len(words) > 1 else ''.join(words)


def _default(function: Callable, parameter: str) -> Any:
    import inspect
    return inspect.signature(function).parameters[parameter].default


def _header(meta: Dict[str, Any], sizes: Sizes, seed: int, dataset: str) -> Dict[str, Any]:
    from pegflex_lab.experiments import Z95
    return {'date': meta['date'], 'machine': meta['machine'], 'commit': meta['commit'],
            'seconds': f'{meta["seconds"]:.0f}', 'argv': ' '.join(meta['argv']),
            'seed': seed, 'quick': snippet('quick') + ' ' if sizes.quick else '',
            'trials': sizes.trials, 'level': f'{100 * math.erf(Z95 / math.sqrt(2)):.0f}',
            'dataset': os.path.basename(dataset), 'training': ', '.join(TRAINING)}


def _table2(rows: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    from pegflex_model.constants import DEFAULT_GRASP_DEPTH, MODELS as models
    from pegflex_model.validate import calibrate_grasp_depth
    lines = []
    for r in rows:
        measured = '-' if r['measured_mm'] is None else f'{r["measured_mm"]:.2f}'
        lines.append(f'| {r["length_mm"]} mm | {r["youngs_mpa"]:.1f} | {measured} | '
                     f'{r["paper_mm"]:.2f} | {r["default_mm"]:.2f} | ' +
                     ' | '.join(f'{r[m + "_mm"]:.2f}' for m in models) + ' |')
    fit_length = _default(calibrate_grasp_depth, 'length_mm')
    measured = [r for r in rows if r['measured_mm'] is not None]
    fit = next(r for r in measured if r['length_mm'] == fit_length)
    return {'model_columns': ' | '.join(models), 'model_align': '---:|' * len(models),
            'table2_rows': '\n'.join(lines),
            'grasp': f'{1e3 * DEFAULT_GRASP_DEPTH:.1f}', 'fit_length': fit_length,
            'fit_e': f'{fit["youngs_mpa"]:g}',
            'predicted': _and(r['length_mm'] for r in measured if r is not fit)}


def _table2_checks(table2: Dict[str, Any]) -> Dict[str, Any]:
    """Return the leave-one-out and worst-error lines of Table 2 ('' for older results)."""
    loo = table2.get('leave_one_out')
    worst = table2.get('worst_error_mm')
    if not loo or not worst:
        return {'table2_checks': ''}
    lines = ['Leave one out (the grasp depth fitted on the two other measured strips, then '
             'this strip predicted, `auto`):', '',
             '| strip | grasp depth fitted on the others [mm] | predicted | measured | error |',
             '|---|---:|---:|---:|---:|']
    lines += [f'| {r["length_mm"]} mm | {r["grasp_depth_mm"]:.2f} | {r["predicted_mm"]:.2f} | '
              f'{r["measured_mm"]:.2f} | {r["error_mm"]:+.2f} |' for r in loo]
    lines += ['', 'Largest error against the measured means, per model: ' + ', '.join(
        f'{name} {value:.2f} mm' for name, value in worst.items()) + '.']
    return {'table2_checks': '\n' + '\n'.join(lines)}


def _standin(results: Dict[str, Any], lengths: Dict[str, Any], sizes: Sizes
             ) -> Dict[str, Any]:
    """Return the figures of the stand-in, success-against-length and two-step sections."""
    sens = results['sensitivity']
    sensitivity = [f'| {label} | {pct(rate)} | '
                   f'{mm(rate["clearance_m"], rate["clearance_half_m"])} |'
                   for label, rate in sens['rates'].items()]
    rows = []
    for name, v in sorted(lengths.items(), key=lambda kv: kv[1]['free_length_m']):
        r = v['rates']
        camera = pct(r['camera']) if 'camera' in r else '-'
        if 'learned' not in r:
            rows.append(f'| {name} | {1e3 * v["free_length_m"]:.1f} | {100 * v["bias"]:+.1f} % | '
                        f'refused | {camera} | {pct(r["straight"])} | - | - | - |')
            continue
        learned = r['learned']
        rows.append(f'| {name} | {1e3 * v["free_length_m"]:.1f} | {100 * v["bias"]:+.1f} % | '
                    f'{pct(learned)} | {camera} | {pct(r["straight"])} | '
                    f'{mm(v["sim"]["learned"]["clearance_m"])} | '
                    f'{mm(learned["clearance_m"], learned["clearance_half_m"])} | '
                    f'{mm(learned.get("success_clearance_m", float("nan")))} |')
    two = results['two_step/objects']
    steps = [f'| {name} | {100 * v["bias"]:+.1f} % | {pct(v["sampled"])} | {pct(v["before"])} | '
             f'{pct(v["after"])} | {mm(v["sim_clearance_before_m"])} | '
             f'{mm(v["before"]["clearance_m"], v["before"]["clearance_half_m"])} | '
             f'{mm(v["after"]["clearance_m"], v["after"]["clearance_half_m"])} |'
             for name, v in two['objects'].items()]
    biases, bias_objects = [], []
    for bias in sizes.biases:
        name, t = next(iter(results[f'two_step/bias{bias:+.2f}']['objects'].items()))
        c = next(iter(results[f'closed_loop/bias{bias:+.2f}']['objects'].values()))
        biases.append(f'| {100 * bias:+.0f} % | {pct(t["before"])} | {pct(t["after"])} | '
                      f'{pct(c["with"])} | {pct(c["without"])} |')
        bias_objects += [name] if name not in bias_objects else []
    return {'sensitivity_object': sens['object'],
            'sensitivity_bias': f'{100 * sens["bias"]:+.1f}',
            'sensitivity_rows': '\n'.join(sensitivity), 'length_rows': '\n'.join(rows),
            'paper_clearance': f'{PAPER_REAL_CLEARANCE["clearance_mm"]:g}',
            'paper_length': PAPER_REAL_CLEARANCE['length_mm'], 'learn': two['learn'],
            'real_particles': two['real_particles'],
            'real_experiences': two['real_experiences'], 'evaluate': two['evaluate'],
            'two_step_rows': '\n'.join(steps), 'bias_object': _and(bias_objects),
            'bias_rows': '\n'.join(biases)}


def _transfer(results: Dict[str, Any]) -> Dict[str, Any]:
    """Return the figures of the transfer section, with its headline (inside the range)."""
    from pegflex_lab.experiments import STRAIGHT, wilson
    unseen = merged_transfer(results, [f'transfer/{i}' for i in range(TRANSFER_PARTS)])
    tr = results['transfer/0']
    rows = []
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
        rows.append(f'| {name} | {source} | {1e3 * v["free_length_m"]:.1f} | '
                    f'{"yes" if v["inside"] else "no"} ({v["outside_distance"]:.3f}) | '
                    f'{v["nearest"]} | {learned} | {pct(r["straight"])} | {pct(r["nearest"])} | '
                    f'{camera} |')
    inside = [v for v in merged_dynamic(results).values() if v['inside'] and 'rates' in v]
    goal = f'{100 * TRANSFER_GOAL:.0f}'
    headline = []
    for method, (k, n) in pooled.items():
        if n:
            lo, hi = wilson(k, n)
            headline.append(snippet('inside_quasi_static', method=method, draws=tr['n'], k=k,
                                    n=n, rate=f'{100 * k / n:.1f}', low=f'{100 * lo:.1f}',
                                    high=f'{100 * hi:.1f}', goal=goal))
        dk, dn, sk = pool(inside, method)
        if dn:
            lo, hi = wilson(dk, dn)
            headline.append(snippet('inside_dynamic', method=method, draws=dynamic_n(results),
                                    k=dk, n=dn, rate=f'{100 * dk / dn:.1f}',
                                    low=f'{100 * lo:.1f}', high=f'{100 * hi:.1f}', goal=goal,
                                    static_k=sk, static_rate=f'{100 * sk / dn:.1f}'))
    return {'transfer_training': ', '.join(tr['training']), 'sigma_o': tr['sigma_o'],
            'straight': ', '.join(f'{c:g}' for c in STRAIGHT), 'transfer_n': tr['n'],
            'transfer_rows': '\n'.join(rows), 'inside_headline': '\n'.join(headline),
            'training_count': _count(len(tr['training']))}


def _closed_loop(results: Dict[str, Any], sizes: Sizes) -> Dict[str, Any]:
    loop = results['closed_loop/objects']
    objects = dict(loop['objects'])
    for bias in sizes.biases:
        for name, v in results[f'closed_loop/bias{bias:+.2f}']['objects'].items():
            objects[f'{name} (E {100 * bias:+.0f} %)'] = v
    rows = [f'| {name} | {100 * v["bias"]:+.1f} % | {pct(v["without"])} | {pct(v["with"])} | '
            f'{mm(v["tip_error_before_m"])} | {mm(v["tip_error_after_m"])} |'
            for name, v in objects.items()]
    return {'camera_points': loop['camera']['points'],
            'camera_noise': f'{1e3 * loop["camera"]["noise_m"]:.1f}',
            'closed_loop_rows': '\n'.join(rows)}


def _dynamic(results: Dict[str, Any]) -> Dict[str, Any]:
    """Return the figures of the dynamic section: its table and how far it agrees."""
    from pegflex_lab.standin import StandIn
    dynamic = merged_dynamic(results)
    inside = [v for v in dynamic.values() if v['inside'] and 'rates' in v]
    seconds = [v['seconds'] for v in inside if math.isfinite(v['seconds'])]
    links = next((results[k]['links'] for k in results if k.startswith('dynamic/')), 0)
    rows = []
    for name, v in dynamic.items():
        if not v['inside'] or 'rates' not in v:
            continue
        r, q, a = v['rates'], v['static'], v['agree']
        n = r['learned']['n']
        rows.append(f'| {name} | {pct(r["learned"])} | {pct(q["learned"])} | {a["learned"]}/{n} '
                    f'| {pct(r["camera"])} | {pct(q["camera"])} | {a["camera"]}/{n} |')
    agree = sum(v['agree'][m] for v in inside for m in ('learned', 'camera'))
    total = sum(v['rates'][m]['n'] for v in inside for m in ('learned', 'camera'))
    diff = [abs(d - c) for v in inside for t in v['trials'].values()
            for ok_d, d, ok_q, c in zip(t['dynamic_success'], t['dynamic_clearance_m'],
                                        t['static_success'], t['static_clearance_m'])
            if ok_d and ok_q]
    paragraphs = []
    if total:
        paragraphs.append(snippet(
            'agreement', agree=agree, total=total,
            mean_difference=mm(float(np.mean(diff))) if diff else '-',
            largest_difference=mm(float(np.max(diff))) if diff else '-',
            seconds=f'{np.mean(seconds):.2f}', corner_error=f'{DYNAMIC_CORNER_ERROR_MM:g}'))
        split = [(ok_d, d if ok_d else c) for v in inside for t in v['trials'].values()
                 for ok_d, d, ok_q, c in zip(t['dynamic_success'], t['dynamic_clearance_m'],
                                             t['static_success'], t['static_clearance_m'])
                 if ok_d != ok_q]
        only = [c for ok_d, c in split if ok_d]
        if split:
            paragraphs.append(snippet(
                'disagreement', disagreements=len(split), dynamic_only=len(only),
                median_clearance=mm(float(np.median(only))) if only else '-',
                largest_clearance=mm(float(np.max(only))) if only else '-', dynamic_links=links,
                static_links=_default(StandIn, 'settings').links))
    return {'dynamic_draws': dynamic_n(results), 'dynamic_links': links,
            'dynamic_rows': '\n'.join(rows), 'agreement': '\n\n'.join(paragraphs)}


#: The task settings whose learning study ``report`` runs (pegflex_lab.task keys).
STUDY_TASKS = ('tip-levelled', 'fixed-p0-0.5-low')


def _learning(out: str) -> str:
    """
    Return the learning studies' pooled held-out results, read from ``out``/study/*/results.json.

    Every figure comes from those files (written by ``study``); a study's own page has the rest.
    """
    from pegflex_lab.evaluation import CONDITIONS
    from pegflex_lab.study_run import goals, rate_text
    found = sorted(glob.glob(os.path.join(out, 'study', '*', 'results.json')))
    if not found:
        return f'No learning study in `{out}/study/` (run `ros2run pegflex_lab study`).'
    blocks = []
    for path in found:
        with open(path) as f:
            r = json.load(f)
        meta, ind = r['meta'], r['independent']
        pooled = ind['pooled_inside'] or ind['pooled']
        task = meta.get('task', 'tip-levelled')
        rows = [f'| {m} | {rate_text(pooled.get(m))} |' for m in CONDITIONS if m in pooled]
        blocks.append(
            f'### Task setting `{task}` ([study-{task}.md](study-{task}.md))\n\n'
            f'{meta.get("task_name", task)}; {len(ind["inside_objects"])} held-out objects '
            f'inside the training range, {ind["trials"]} paired trials each, on the '
            f'independent truth; commit `{meta["commit"]}`, {meta["date"]}'
            f'{", --quick: no result" if meta.get("quick") else ""}.\n\n'
            '| condition | inserted, pooled held-out (95 % Wilson) |\n|---|---:|\n' +
            '\n'.join(rows) + '\n\n' + '\n'.join(goals(pooled)))
    return '\n\n'.join(blocks)


def _table1_sensitivity(out: str) -> str:
    """Return the Table 1 sensitivity study's verdict, read from ``out``/table1/results.json."""
    path = os.path.join(out, 'table1', 'results.json')
    if not os.path.exists(path):
        return f'No Table 1 sensitivity study in `{out}/table1/` (`ros2run pegflex_lab table1`).'
    with open(path) as f:
        r = json.load(f)
    return (f'The settings the paper leaves open, searched ([table1.md](table1.md), '
            f'{len(r["rows"])} settings, commit `{r["commit"]}`): {r["verdict"]} The closest '
            "setting is found by search over those settings against the paper's three "
            'fractions: a fit of the open settings, not a prediction.')


def run_studies(out: str, tasks: Sequence[str], quick: bool, jobs: int,
                log: Any = print) -> None:
    """Run ``table1``, ``settings`` and each task setting's ``study`` into ``out``."""
    from pegflex_lab import settings, study_run, table1
    for name, command in (('table1', table1.main), ('settings', settings.main)):
        if not tasks:
            break
        log(f'report: {name}')
        if command(['--out', out] + (['--quick'] if quick else [])) != 0:
            raise RuntimeError(f'{name} failed')
    for task in tasks:
        argv = ['--out', out, '--task', task, '--jobs', str(max(jobs, 1))] + \
            (['--quick'] if quick else ['--fem', 'medium'])
        log(f'report: study {" ".join(argv)}')
        if study_run.main(argv) != 0:
            raise RuntimeError(f'study {" ".join(argv)} failed')


def _benchmarks(bench_dir: str, out: str) -> str:
    """
    Return the benchmark tables of ``bench_dir``, each under a heading of its own.

    A ``*_history.md`` page (earlier runs kept as they were written) is linked, not copied.
    """
    blocks = []
    for path in sorted(glob.glob(os.path.join(bench_dir, '*.md'))):
        with open(path) as f:
            text = f.read().strip().splitlines()
        title = text[0].lstrip('# ') if text else os.path.basename(path)
        link = os.path.relpath(path, out)
        if path.endswith('_history.md'):
            blocks.append(f'### {title} ([{os.path.basename(path)}]({link}))\n\nEarlier runs, '
                          'kept as they were written: see the page.\n')
            continue
        body = [line.replace('# ', '#### ', 1) if line.startswith('#') else line
                for line in text[1:]]
        blocks.append(f'### {title} ([{os.path.basename(path)}]({link}))\n\n' +
                      ''.join(line + '\n' for line in body))
    return '\n'.join(blocks)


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
    parser.add_argument('--studies', default=','.join(STUDY_TASKS), metavar='TASKS',
                        help='task settings whose learning study (study) runs first, '
                        f'comma-separated (default {",".join(STUDY_TASKS)}; none: none)')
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
    from pegflex_lab.task import task as task_setting
    studies = [t for t in args.studies.split(',') if t and t != 'none']
    try:
        for t in studies:
            task_setting(t)
    except ValueError as exc:
        print(f'report: --studies: {exc}', file=sys.stderr)
        return 2
    sizes = Sizes(args.quick, args.dynamic_trials)
    start = time.monotonic()
    run_studies(args.out, studies, args.quick, args.jobs or os.cpu_count() or 1,
                log=lambda m: print(m, file=sys.stderr))
    results = run(jobs(sizes, dataset, args.seed), args.jobs or os.cpu_count() or 1,
                  log=lambda m: print(m, file=sys.stderr))
    meta = run_meta(argv, args.seed, args.quick, time.monotonic() - start, dataset)
    page = write(args.out, results, meta, args.benchmarks)
    print(f'report: wrote {page} and {os.path.join(args.out, "report")}/ '
          f'({time.monotonic() - start:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
