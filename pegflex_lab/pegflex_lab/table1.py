# SPDX-License-Identifier: Apache-2.0
"""
table1: a sensitivity study of Table 1 over the settings the paper leaves open.

Issue #11 asks for a sensitivity study over what the paper does not give: the hole, P0 (its
standoff and height), the cp box and the judging window. For every setting of a grid this
command sweeps strip_40, strip_60 and strip_80 over a 3-D cp grid (default 20^3 = 8000, the
paper's count; the simulator's fast path, ROS-free) and counts Table 1's bins: collision (every
failure) and successes by minimal clearance 0-2, 2-4 and > 4 mm.

The settings (each axis includes the cell's default):

- ``hole``: the plate's opening along z [m] (``CellGeometry.hole_height``);
- ``standoff``: the tip levelled this many free lengths in front of the hole at P0
  (``TrajectoryLimits.standoff``);
- ``height``: P0 raised by this much [m] above the planner's tip-levelled P0 (pitch kept: the
  levelled tip lies ``height`` above the hole centre);
- ``box``: the cp box, every axis over ``0.5 -+ box`` (the default ``CP_BOX`` is 1.0: [-0.5,
  1.5]);
- ``window``: how deep the tip must get, [m] behind the plate's rear face
  (``SweepSettings.target_depth``; minus the plate thickness is the front face). The success
  rule is the sweep's: the tip reaches that depth with no contact at any pose up to then, and
  the minimal clearance is taken over those poses; so the window is which part of the motion
  is judged.

Distance to the paper: the largest absolute difference of the three strips' success fractions
(``max |f - f_paper|``, ties: the sum of absolute differences of the twelve bin fractions). The
goal is that distance at most 0.05. P1 is the planner's in every setting.
"""

import argparse
from dataclasses import asdict, dataclass
import datetime
import itertools
import json
import os
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from pegflex_lab.report import BUCKETS, PAPER_TABLE1

#: The strips of Table 1, in the paper's order of length.
STRIPS = ('strip_40', 'strip_60', 'strip_80')
#: The goal: every strip's success fraction within this of the paper's.
GOAL = 0.05
#: [m] the clearance cap of the study: the largest bin edge (the bins need no more).
CAP = 0.004


@dataclass(frozen=True)
class Table1Setting:
    """One setting of the study (see the module docstring for each field and its unit)."""

    hole: float = 0.014       # [m] opening along z
    standoff: float = 0.25    # [free lengths] levelled tip in front of the hole at P0
    height: float = 0.0       # [m] P0 above the planner's
    box: float = 1.0          # [-] cp box half extent around 0.5, every axis
    window: float = 0.0       # [m] tip depth behind the plate's rear face that counts

    def cp_box(self) -> Tuple[Tuple[float, float], ...]:
        """Return the cp box (x, z, pitch) of this setting."""
        return ((0.5 - self.box, 0.5 + self.box),) * 3

    def label(self) -> str:
        """Return the setting in one short line (mm, free lengths)."""
        return (f'hole {1e3 * self.hole:g} mm, standoff {self.standoff:g}, height '
                f'{1e3 * self.height:+g} mm, box {self.box:g}, window {1e3 * self.window:+g} mm')


#: The grid of the full study: every combination of these values (defaults included). Sized
#: to about 10 min of one core at 20^3 cps (the cost is per (standoff, height, box) and per
#: hole; windows are nearly free); a coarser exploratory look over wider ranges (holes 10-20
#: mm, standoffs 0.1-1, heights -7.5 to +12.5 mm, boxes 0.5-2) put its closest settings here.
GRID = {
    'hole': (0.012, 0.014, 0.016, 0.020),
    'standoff': (0.1, 0.25, 0.5),
    'height': (-0.005, 0.0, 0.005, 0.0075, 0.010, 0.0125),
    'box': (1.0, 1.5, 2.0),
    'window': (-0.005, 0.0, 0.005),
}
#: The grid of ``--quick`` (CI): two values per axis, defaults included.
QUICK_GRID = {
    'hole': (0.012, 0.014),
    'standoff': (0.25, 0.5),
    'height': (0.0, 0.005),
    'box': (1.0, 1.5),
    'window': (-0.005, 0.0),
}
DEFAULT = Table1Setting()


def paper_fractions() -> Dict[str, np.ndarray]:
    """Return the paper's Table 1 as bin fractions (collision, 0-2, 2-4, > 4 mm) per strip."""
    return {n: np.asarray(PAPER_TABLE1[n], dtype=np.float64) / sum(PAPER_TABLE1[n])
            for n in STRIPS}


def settings_of(grid: Dict[str, Sequence[float]]) -> List[Table1Setting]:
    """Return every combination of a grid's values as settings (the order of the loops)."""
    keys = ('hole', 'standoff', 'height', 'box', 'window')
    return [Table1Setting(**dict(zip(keys, v)))
            for v in itertools.product(*(grid[k] for k in keys))]


def _prepare(name: str, setting: Table1Setting, geometry: Any) -> Any:
    """Return the prepared strip of a setting (P0 from its standoff and height)."""
    from pegflex_executor.trajectory import start_pose, TrajectoryLimits
    from pegflex_sim import objects
    from pegflex_sim.evaluate import prepare, SweepSettings
    settings = SweepSettings()
    obj = objects.resolve(name)
    deformation = objects.model(obj, 0.0, settings.model)
    limits = TrajectoryLimits(standoff=setting.standoff)
    start = None  # the planner's own P0, exactly as the sweep's
    if setting.height != 0.0:
        p0, _ = start_pose(deformation.section, obj.material, geometry, limits, settings.model)
        start = p0 + np.array([0.0, setting.height, 0.0])
    return prepare(name, deformation.section, obj.material, geometry, settings, limits,
                   cp_box=setting.cp_box(), start=start)


def evaluate(prepared: Any, cps: np.ndarray, geometries: Sequence[Any],
             windows: Sequence[float], chunk: int = 256, cap: float = CAP) -> np.ndarray:
    """
    Judge cps for several holes and judging windows at once; return the Table 1 counts.

    The poses and the placed chain are computed once per chunk; the distances once per hole,
    over the poses up to the deepest window's first pose at depth (a shallower window's poses
    are a prefix of those); each window is then judged as
    :func:`pegflex_sim.evaluate.evaluate_fast` judges (the same poses, distances and
    :func:`pegflex_sim.clearance.outcome`).

    :param prepared: a :class:`pegflex_sim.evaluate.PreparedObject`.
    :param cps: (k, 3) float, normalised control points.
    :param geometries: cell geometries (only the rim differs between them).
    :param windows: [m] target depths behind the plate's rear face.
    :param cap: [m] clearances above this are taken as this: the counts are those of the
        sweep's cap (``SweepSettings.clearance_cap``, 10 mm) when ``cap`` is at least the
        largest bin edge (4 mm), and a smaller cap skips more bodies (faster).
    :return: (len(geometries), len(windows), 4) int, the counts of :data:`BUCKETS`.
    """
    from pegflex_lab.report import counts
    from pegflex_sim.chain import place
    from pegflex_sim.clearance import chain_distance, outcome, Rim
    from pegflex_sim.evaluate import poses_for
    chain = prepared.chain
    rims = [Rim.from_geometry(g) for g in geometries]
    targets = [float(prepared.geometry.plate_back_x + w) for w in windows]
    deepest = max(targets)
    success = np.zeros((len(rims), len(targets), len(cps)), dtype=bool)
    clearance = np.zeros(success.shape)
    for lo in range(0, len(cps), chunk):
        poses = poses_for(prepared, cps[lo:lo + chunk])
        k, n = poses.shape[:2]
        flat = poses.reshape(-1, 3)
        centres, directions, tip = place(chain, flat, prepared.angles_at(flat[:, 2]))
        tip_x = tip[:, 0].reshape(k, n)
        index = np.arange(n)[None, :]
        firsts = []
        for target in targets:
            at_depth = tip_x >= target
            firsts.append(np.where(np.any(at_depth, axis=1), np.argmax(at_depth, axis=1),
                                   n - 1))
        active = (index <= firsts[targets.index(deepest)][:, None]).reshape(-1)
        for h, rim in enumerate(rims):
            dist = chain_distance(rim, centres, directions, chain.body_length,
                                  chain.thickness, chain.width, cap, active).reshape(k, n)
            for w, (target, first) in enumerate(zip(targets, firsts)):
                min_d = np.min(np.where(index <= first[:, None], dist, np.inf), axis=1)
                s, c = outcome(min_d, tip_x[np.arange(k), first], target)
                success[h, w, lo:lo + k], clearance[h, w, lo:lo + k] = s, c
    out = np.zeros((len(rims), len(targets), len(BUCKETS)), dtype=np.int64)
    for h in range(len(rims)):
        for w in range(len(targets)):
            c = counts(success[h, w], clearance[h, w])
            out[h, w] = [c[b] for b in BUCKETS]
    return out


def study(grid: Dict[str, Sequence[float]], cp_grid: int = 20,
          strips: Sequence[str] = STRIPS, log: Any = None) -> List[Dict[str, Any]]:
    """
    Sweep the strips in every setting of ``grid``; return one row per setting.

    A row: ``setting`` (the fields), ``label``, ``default`` (the cell's own setting),
    ``strips`` (per strip: the counts of :data:`BUCKETS`, ``total``, ``success``: the success
    fraction, ``planned``: False when the planner refused the strip, every cp then counted
    a failure), ``distance`` and ``bin_l1`` (:func:`distance`).
    """
    from pegflex_common.cell_geometry import load
    from pegflex_executor.trajectory import PlanningError
    from pegflex_sim.evaluate import control_points
    geometry = load()
    holes = [geometry.with_overrides({'hole_height': h}) for h in grid['hole']]
    windows = list(grid['window'])
    table: Dict[Table1Setting, Dict[str, Dict[str, Any]]] = {}
    bases = list(itertools.product(grid['standoff'], grid['height'], grid['box']))
    start = time.monotonic()
    for i, (standoff, height, box) in enumerate(bases):
        base = Table1Setting(standoff=standoff, height=height, box=box)
        cps = control_points(cp_grid, base.cp_box())
        for name in strips:
            planned = True
            try:
                counted = evaluate(_prepare(name, base, geometry), cps, holes, windows)
            except PlanningError:
                planned = False
                counted = np.zeros((len(holes), len(windows), len(BUCKETS)), dtype=np.int64)
                counted[..., 0] = len(cps)
            for h, hole in enumerate(grid['hole']):
                for w, window in enumerate(windows):
                    s = Table1Setting(hole, standoff, height, box, window)
                    entry = {b: int(v) for b, v in zip(BUCKETS, counted[h, w])}
                    entry.update(total=len(cps), planned=planned,
                                 success=1.0 - entry['collision'] / len(cps))
                    table.setdefault(s, {})[name] = entry
        if log:
            log(f'table1: {i + 1}/{len(bases)} (standoff {standoff:g}, height '
                f'{1e3 * height:+g} mm, box {box:g}) {time.monotonic() - start:.0f} s')
    rows = []
    for s in settings_of(grid):
        d, l1 = distance(table[s])
        rows.append({'setting': asdict(s), 'label': s.label(), 'default': s == DEFAULT,
                     'strips': table[s], 'distance': d, 'bin_l1': l1})
    return rows


def distance(strips: Dict[str, Dict[str, Any]]) -> Tuple[float, float]:
    """
    Return a setting's distance to the paper and its tie-break.

    distance: ``max |f - f_paper|`` over the strips, f the success fraction; tie-break: the sum
    over strips and bins of ``|bin fraction - the paper's|``.
    """
    paper = paper_fractions()
    d = max(abs(e['success'] - (1.0 - paper[n][0])) for n, e in strips.items())
    l1 = sum(float(np.sum(np.abs(_fractions(e) - paper[n]))) for n, e in strips.items())
    return float(d), float(l1)


def _fractions(entry: Dict[str, Any]) -> np.ndarray:
    return np.array([entry[b] for b in BUCKETS], dtype=np.float64) / entry['total']


def closest(rows: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Return the row with the smallest (distance, bin_l1); the first such in grid order."""
    return min(rows, key=lambda r: (r['distance'], r['bin_l1']))


def closest_bins(rows: Sequence[Dict[str, Any]], goal: float = GOAL
                 ) -> Optional[Dict[str, Any]]:
    """Return, of the rows that meet the goal, the one with the smallest ``bin_l1`` (or None)."""
    meeting = [r for r in rows if r['distance'] <= goal]
    return min(meeting, key=lambda r: (r['bin_l1'], r['distance'])) if meeting else None


def worst_bin(row: Dict[str, Any]) -> Tuple[str, str, float]:
    """Return (strip, bin, residual bin fraction) of a row's largest absolute bin residual."""
    res = residuals(row)
    return max(((n, b, v) for n, e in res.items() for b, v in e['bins'].items()),
               key=lambda x: abs(x[2]))


def residuals(row: Dict[str, Any]) -> Dict[str, Dict[str, Any]]:
    """
    Return a row's residual against the paper, per strip.

    ``success``: f - f_paper; ``bins``: bin fraction - the paper's; ``counts``: the same per
    8000 cps (the paper's count), rounded (the residual counts when the grid is 20^3).
    """
    paper = paper_fractions()
    out = {}
    for name, e in row['strips'].items():
        diff = _fractions(e) - paper[name]
        out[name] = {'success': e['success'] - (1.0 - paper[name][0]),
                     'bins': dict(zip(BUCKETS, diff.tolist())),
                     'counts': {b: int(round(8000 * (e[b] / e['total']))) - PAPER_TABLE1[name][i]
                                for i, b in enumerate(BUCKETS)}}
    return out


def reach(rows: Sequence[Dict[str, Any]], goal: float = GOAL) -> Dict[str, Dict[str, Any]]:
    """
    Return, per strip, what the grid can reach.

    ``low``/``high``: the success fraction's range over every setting; ``paper``: the paper's;
    ``inside``: the paper's value in that range; ``best``: the smallest |f - f_paper| of any
    setting; ``within``: how many settings bring this strip within ``goal``; ``others``: over
    those settings, every other strip's range of fractions and its smallest |f - f_paper|.
    """
    paper = {n: 1.0 - f[0] for n, f in paper_fractions().items()}
    names = list(rows[0]['strips'])
    out = {}
    for name in names:
        f = np.array([r['strips'][name]['success'] for r in rows])
        near = [r for r in rows if abs(r['strips'][name]['success'] - paper[name]) <= goal]
        others = {}
        for other in names:
            if other == name or not near:
                continue
            g = np.array([r['strips'][other]['success'] for r in near])
            others[other] = {'low': float(g.min()), 'high': float(g.max()),
                             'best': float(np.min(np.abs(g - paper[other])))}
        out[name] = {'low': float(f.min()), 'high': float(f.max()), 'paper': paper[name],
                     'inside': bool(f.min() <= paper[name] <= f.max()),
                     'best': float(np.min(np.abs(f - paper[name]))), 'within': len(near),
                     'others': others}
    return out


def one_at_a_time(rows: Sequence[Dict[str, Any]], centre: Dict[str, float]
                  ) -> Dict[str, List[Dict[str, Any]]]:
    """Return, per axis, the rows that differ from ``centre`` (a setting) in that axis only."""
    out: Dict[str, List[Dict[str, Any]]] = {}
    for axis in centre:
        out[axis] = [r for r in rows if all(r['setting'][k] == v for k, v in centre.items()
                                            if k != axis)]
    return out


def main(argv: Optional[List[str]] = None) -> int:
    """Run the study; print the closest setting and write it (--out) as Markdown and JSON."""
    from pegflex_lab.paper_report import commit, machine
    p = argparse.ArgumentParser(prog='table1', description=__doc__.split('\n')[1])
    p.add_argument('--grid', type=int, default=20, help='cp points per axis (default 20)')
    p.add_argument('--out', help='write table1.md and table1/results.json here')
    p.add_argument('--quick', action='store_true', help='two values per setting axis, a 4^3 '
                   'cp grid: checks the path')
    args = p.parse_args(argv)
    if args.grid < 1:
        print('table1: --grid must be >= 1', file=sys.stderr)
        return 2
    grid, cp_grid = (QUICK_GRID, 4) if args.quick else (GRID, args.grid)
    start = time.monotonic()
    rows = study(grid, cp_grid, log=lambda m: print(m, file=sys.stderr, flush=True))
    seconds = time.monotonic() - start
    best = closest(rows)
    met = 'met' if best['distance'] <= GOAL else 'not met'
    print(f'closest to the paper: {best["label"]}: max |f - f_paper| = '
          f'{best["distance"]:.3f} (goal {GOAL}: {met})')
    for name, e in best['strips'].items():
        print(f'  {name}: ' + ' '.join(f'{b} {e[b]}' for b in BUCKETS) +
              f', success {e["success"]:.3f}')
    if args.out:
        command = ' '.join(['table1'] + (sys.argv[1:] if argv is None else list(argv)))
        write(args.out, rows, grid, cp_grid, command, machine(), commit(), seconds)
    return 0


_AXES = (('hole', 'hole [mm]', 1e3), ('standoff', 'standoff [free lengths]', 1.0),
         ('height', 'P0 height [mm]', 1e3), ('box', 'cp box half extent', 1.0),
         ('window', 'window [mm behind the rear face]', 1e3))


def _value(axis: str, value: float) -> str:
    scale = {a: s for a, _, s in _AXES}[axis]
    return f'{scale * value:g}'


def _bins_table(row: Dict[str, Any]) -> List[str]:
    res = residuals(row)
    lines = ['| strip | collision | 0-2 mm | 2-4 mm | > 4 mm | success | paper | paper success '
             '| residual per 8000 cps (collision, 0-2, 2-4, > 4) | residual bin fractions '
             '| residual success |', '|---|---:|---:|---:|---:|---:|---|---:|---|---|---:|']
    paper = paper_fractions()
    for name, e in row['strips'].items():
        r = res[name]
        lines.append(f'| {name} | ' + ' | '.join(str(e[b]) for b in BUCKETS) +
                     f' | {e["success"]:.3f} | ' + ' / '.join(map(str, PAPER_TABLE1[name])) +
                     f' | {1.0 - paper[name][0]:.3f} | ' +
                     ' / '.join(f'{r["counts"][b]:+d}' for b in BUCKETS) + ' | ' +
                     ' / '.join(f'{r["bins"][b]:+.3f}' for b in BUCKETS) +
                     f' | {r["success"]:+.3f} |')
    return lines


def _fraction_cells(row: Dict[str, Any]) -> str:
    return ' | '.join(f'{e["success"]:.3f}' for e in row['strips'].values())


def verdict(rows: Sequence[Dict[str, Any]], goal: float = GOAL) -> str:
    """Return the study's conclusion in a few sentences, every figure from ``rows``."""
    best, r = closest(rows), reach(rows, goal)
    if best['distance'] <= goal:
        meeting = sum(x['distance'] <= goal for x in rows)
        name, b, v = worst_bin(best)
        fit = closest_bins(rows, goal)
        n2, b2, v2 = worst_bin(fit)
        return (f"The goal is met: in the closest setting every strip's success fraction is "
                f"within {goal} of the paper's (largest difference {best['distance']:.3f}); "
                f'{meeting} of the {len(rows)} settings meet it. The clearance bins are matched '
                f'less well: its largest bin residual is {v:+.3f} of the cps ({name}, {b}). '
                f'Of the settings that meet the goal, the one closest per bin (sum of |bin '
                f'fraction differences| {fit["bin_l1"]:.3f} against {best["bin_l1"]:.3f}) is '
                f'{fit["label"]}, its largest bin residual {v2:+.3f} ({n2}, {b2}).')
    off = [n for n, e in best['strips'].items()
           if abs(e['success'] - r[n]['paper']) > goal]
    text = (f'The goal is not met: no setting of the grid brings all three strips within '
            f'{goal}; the closest misses by {best["distance"]:.3f} (' +
            ', '.join(f'{n} {best["strips"][n]["success"]:.3f} against '
                      f'{r[n]["paper"]:.3f}' for n in off) + ').')
    alone = [n for n, e in r.items() if e['best'] > goal]
    if alone:
        text += ' Out of reach on its own: ' + '; '.join(
            f'{n} (its fraction spans {e["low"]:.3f} to {e["high"]:.3f} over the grid, the '
            f'paper\'s {e["paper"]:.3f}, at best {e["best"]:.3f} away)'
            for n, e in ((n, r[n]) for n in alone)) + '.'
    else:
        text += (' Each strip alone can be brought within the goal, but not all at once: '
                 + '; '.join(
                     f'of the {e["within"]} settings that bring {n} within {goal}, the best '
                     'leave ' + ', '.join(f'{o} {v["best"]:.3f} away (it spans '
                                          f'{v["low"]:.3f} to {v["high"]:.3f})'
                                          for o, v in e['others'].items())
                     for n, e in r.items()) + '.')
    return text


def write(out: str, rows: List[Dict[str, Any]], grid: Dict[str, Sequence[float]],
          cp_grid: int, command: str, machine: str, commit: str, seconds: float) -> None:
    """Write ``<out>/table1.md`` and ``<out>/table1/results.json``."""
    os.makedirs(os.path.join(out, 'table1'), exist_ok=True)
    date = datetime.date.today().isoformat()
    best, r, fit = closest(rows), reach(rows), closest_bins(rows)
    default = next(x for x in rows if x['default'])
    data = {'date': date, 'machine': machine, 'commit': commit, 'command': command,
            'seconds': seconds, 'cp_grid': cp_grid, 'grid': {k: list(v) for k, v in grid.items()},
            'default': asdict(DEFAULT), 'goal': GOAL,
            'distance': "max over strips of |success fraction - the paper's|; ties: sum of "
                        "|bin fraction - the paper's| over strips and bins",
            'paper': {n: list(PAPER_TABLE1[n]) for n in STRIPS},
            'closest': {'setting': best['setting'], 'distance': best['distance'],
                        'bin_l1': best['bin_l1'], 'goal_met': best['distance'] <= GOAL,
                        'residuals': residuals(best)},
            'closest_bins': None if fit is None else {
                'setting': fit['setting'], 'distance': fit['distance'], 'bin_l1': fit['bin_l1'],
                'residuals': residuals(fit)},
            'reach': r, 'verdict': verdict(rows), 'rows': rows}
    with open(os.path.join(out, 'table1', 'results.json'), 'w') as f:
        json.dump(data, f, indent=1)
    strips = list(best['strips'])
    n = len(rows)
    lines = ['# Table 1: the settings the paper leaves open (sensitivity study)', '',
             f'Generated {date} on {machine}, commit {commit}, by `ros2run pegflex_lab '
             f'{command}` ({seconds:.0f} s).', '', (__doc__ or '').split('\n\n', 1)[1].strip(),
             '', '## The grid', '',
             f'{n} settings (every combination), {len(strips)} strips, {cp_grid}^3 = '
             f'{cp_grid ** 3} cps each.', '', "| axis | values | the cell's default |",
             '|---|---|---:|']
    for axis, name, _ in _AXES:
        lines.append(f'| {name} | ' + ', '.join(_value(axis, v) for v in grid[axis]) +
                     f' | {_value(axis, getattr(DEFAULT, axis))} |')
    lines += ['', '## The closest setting', '',
              f'**{best["label"]}**: max |f - f_paper| = {best["distance"]:.3f} (goal '
              f'<= {GOAL}: **{"met" if best["distance"] <= GOAL else "not met"}**; tie-break '
              f'sum of |bin fraction differences| {best["bin_l1"]:.3f}).', '']
    lines += _bins_table(best)
    lines += ['', verdict(rows), '']
    if fit is not None:
        lines += [f'## Closest per bin of the settings within {GOAL}', '',
                  f'**{fit["label"]}**: sum of |bin fraction differences| {fit["bin_l1"]:.3f}, '
                  f'max |f - f_paper| = {fit["distance"]:.3f}.', '']
        lines += _bins_table(fit) + ['']
    lines += ["## The cell's default setting", '',
              f'{default["label"]}: max |f - f_paper| = {default["distance"]:.3f} (what '
              f'`sweep` gives at this cp grid).', '']
    lines += _bins_table(default)
    lines += ['', '## What the grid can reach', '',
              f"Per strip: its success fraction's range over the {n} settings, the smallest "
              f"distance of any setting to the paper's, how many settings bring it within "
              f"{GOAL}, and over those settings the other strips' ranges and smallest "
              'distances.', '',
              '| strip | paper | lowest | highest | paper inside | closest | settings within '
              f'{GOAL} | the other strips over those |', '|---|---:|---:|---:|---|---:|---:|---|']
    for name, e in r.items():
        others = '; '.join(f'{o} {v["low"]:.3f} to {v["high"]:.3f} (closest {v["best"]:.3f})'
                           for o, v in e['others'].items()) or '-'
        lines.append(f'| {name} | {e["paper"]:.3f} | {e["low"]:.3f} | {e["high"]:.3f} | '
                     f'{"yes" if e["inside"] else "no"} | {e["best"]:.3f} | {e["within"]} | '
                     f'{others} |')
    for title, centre in (("the cell's default", default), ('the closest setting', best)):
        lines += ['', f'## One axis at a time, around {title}', '',
                  f"Success fractions with every other axis at {title}'s value.", '',
                  '| axis | value | ' + ' | '.join(strips) + ' | max abs diff |',
                  '|---|---:|' + '---:|' * len(strips) + '---:|']
        for axis, rows_ in one_at_a_time(rows, centre['setting']).items():
            name = {a: t for a, t, _ in _AXES}[axis]
            for x in rows_:
                mark = ' (*)' if x['setting'] == centre['setting'] else ''
                lines.append(f'| {name} | {_value(axis, x["setting"][axis])}{mark} | '
                             f'{_fraction_cells(x)} | {x["distance"]:.3f} |')
    lines += ['', '## Every setting, closest first', '',
              'Per strip: collision / 0-2 / 2-4 / > 4 mm (success fraction); the default '
              'setting marked (d).', '',
              '| # | hole [mm] | standoff | height [mm] | box | window [mm] | ' +
              ' | '.join(strips) + ' | max abs diff |',
              '|---:|---:|---:|---:|---:|---:|' + '---|' * len(strips) + '---:|']
    ranked = sorted(rows, key=lambda x: (x['distance'], x['bin_l1']))
    for i, x in enumerate(ranked):
        s = x['setting']
        cells = ' | '.join('/'.join(str(e[b]) for b in BUCKETS) + f' ({e["success"]:.3f})'
                           for e in x['strips'].values())
        lines.append(f'| {i + 1}{" (d)" if x["default"] else ""} | ' +
                     ' | '.join(_value(a, s[a]) for a, _, _ in _AXES) +
                     f' | {cells} | {x["distance"]:.3f} |')
    with open(os.path.join(out, 'table1.md'), 'w') as f:
        f.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
