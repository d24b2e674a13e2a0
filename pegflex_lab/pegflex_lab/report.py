# SPDX-License-Identifier: Apache-2.0
"""Table 1 style counts, their text and JSON forms, and the Fig. 7 style plot (ROS-free)."""

import math
import textwrap
from typing import Dict, Mapping, Optional, Sequence

import numpy as np

#: Table 1 of the paper (8000 control points per object): collision, 0-2, 2-4, > 4 mm.
PAPER_TABLE1 = {
    'strip_80': (6899, 258, 288, 555),
    'strip_60': (4711, 416, 524, 2349),
    'strip_40': (3418, 678, 1267, 2637),
}

BUCKETS = ('collision', 'clear_0_2', 'clear_2_4', 'clear_gt_4')


def notes(results: Dict[str, Dict[str, object]]) -> str:
    """
    Return the reading of Table 1 against the paper, its figures taken from ``results``.

    ``results``: object -> summary (with the sweep's ``start`` and ``end`` poses); the figures
    quoted are those of the object whose P1 - P0 is shortest in pitch.
    """
    paper = [n for n in ('strip_40', 'strip_60', 'strip_80') if n in results]
    rates = [float(results[n]['success_rate']) for n in paper]
    trend = ''
    if len(paper) > 1:
        holds = all(a >= b for a, b in zip(rates, rates[1:]))
        trend = (f"the paper's trend (the shorter strip succeeds more often) "
                 f"{'holds' if holds else 'does not hold'} here ("
                 + ', '.join(f'{n} {100 * r:.1f} %' for n, r in zip(paper, rates)) + '); ')
    text = ('Reading it against the paper: ' + trend + 'the counts do not match, and they '
            'cannot be expected to: the paper gives neither its cp box, its P0/P1, the hole '
            "size nor its success rule. Here P0 and P1 come from pegflex_executor's trajectory "
            'core (P0 levels the tip a quarter free length in front of the hole centre, P1 is '
            'level at the hole height) and cp scales P1 - P0 per component. A success is the '
            "tip reaching the plate's rear face without any contact before; the minimal "
            'clearance is taken over the poses up to then.')
    posed = {n: e for n, e in results.items() if e.get('start') and e.get('end')}
    if posed:
        name, e = min(posed.items(), key=lambda kv: abs(kv[1]['end'][2] - kv[1]['start'][2]))
        dz = 1e3 * abs(e['end'][1] - e['start'][1])
        dp = math.degrees(abs(e['end'][2] - e['start'][2]))
        failed = int(e['collision'])
        text += (f' For {name}, P1 - P0 is {dz:.1f} mm in z and {dp:.1f} degrees in pitch; '
                 + ('every cp of the box succeeds.' if failed == 0 else
                    f'{failed} of {e["total"]} cps fail.'))
    return textwrap.fill(text, 99)


def counts(success: np.ndarray, clearance: np.ndarray) -> Dict[str, int]:
    """
    Return the Table 1 counts of one object.

    ``collision`` counts every failure (contact, or the tip never at depth); successes are
    split by minimal clearance [0, 2), [2, 4) and >= 4 mm. The four add up to the cp count.
    """
    success = np.asarray(success, dtype=bool)
    mm = np.asarray(clearance, dtype=np.float64) * 1e3
    return {'collision': int(np.sum(~success)),
            'clear_0_2': int(np.sum(success & (mm < 2.0))),
            'clear_2_4': int(np.sum(success & (mm >= 2.0) & (mm < 4.0))),
            'clear_gt_4': int(np.sum(success & (mm >= 4.0)))}


def summary(success: np.ndarray, clearance: np.ndarray, **extra) -> Dict[str, object]:
    """Return the JSON entry of one object: the counts plus totals and ``extra`` fields."""
    entry: Dict[str, object] = dict(counts(success, clearance))
    ok = np.asarray(success, dtype=bool)
    entry['total'] = int(ok.size)
    entry['success_rate'] = float(ok.mean()) if ok.size else 0.0
    entry['mean_clearance_success'] = float(np.mean(clearance[ok])) if ok.any() else 0.0
    entry.update(extra)
    return entry


def table_text(results: Mapping[str, Mapping[str, object]], paper: bool = False) -> str:
    """Return Table 1 as aligned text (with the paper's counts beside, when ``paper``)."""
    header = f'{"object":<20}{"collision":>10}{"0-2 mm":>9}{"2-4 mm":>9}{"> 4 mm":>9}' \
             f'{"total":>8}'
    if paper:
        header += f'   | paper: {"coll.":>6}{"0-2":>6}{"2-4":>6}{"> 4":>6}'
    lines = [header, '-' * len(header)]
    for name, entry in results.items():
        row = f'{name:<20}' + ''.join(f'{int(entry[b]):>{w}}' for b, w in
                                      zip(BUCKETS, (10, 9, 9, 9))) + f'{int(entry["total"]):>8}'
        if paper:
            ref = PAPER_TABLE1.get(name)
            row += '   | ' + (' ' * 7 + ''.join(f'{v:>6}' for v in ref) if ref else '   -')
        lines.append(row)
    return '\n'.join(lines)


def markdown_table(results: Mapping[str, Mapping[str, object]]) -> str:
    """Return Table 1 as a Markdown table, this sweep beside the paper."""
    lines = ['| object | collision | 0-2 mm | 2-4 mm | > 4 mm | paper collision | paper 0-2 | '
             'paper 2-4 | paper > 4 |', '|---|---:|---:|---:|---:|---:|---:|---:|---:|']
    for name, e in results.items():
        ref = PAPER_TABLE1.get(name, ('-',) * 4)
        lines.append(f'| {name} | ' + ' | '.join(str(int(e[b])) for b in BUCKETS) + ' | ' +
                     ' | '.join(str(v) for v in ref) + ' |')
    return '\n'.join(lines)


def plot_fig7(path: str, cps: Mapping[str, np.ndarray], success: Mapping[str, np.ndarray],
              clearance: Mapping[str, np.ndarray], title: Optional[str] = None) -> None:
    """
    Write the Fig. 7 style plot: the 3-D cloud of successful control points per object.

    Points are coloured by minimal clearance [mm].
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = list(cps)
    fig = plt.figure(figsize=(5.0 * max(1, len(names)), 4.8))
    for i, name in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1, projection='3d')
        ok = np.asarray(success[name], dtype=bool)
        pts = np.asarray(cps[name])[ok]
        art = ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=np.asarray(clearance[name])[ok] * 1e3,
                         cmap='viridis', s=4, vmin=0.0, vmax=6.0)
        every = np.asarray(cps[name])
        ax.set_xlim(every[:, 0].min(), every[:, 0].max())
        ax.set_ylim(every[:, 1].min(), every[:, 1].max())
        ax.set_zlim(every[:, 2].min(), every[:, 2].max())
        ax.set_xlabel('cp x')
        ax.set_ylabel('cp z')
        ax.set_zlabel('cp pitch')
        ax.set_title(f'{name}: {int(ok.sum())} successes')
        fig.colorbar(art, ax=ax, shrink=0.6, label='min clearance [mm]')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


def markdown_report(results: Mapping[str, Mapping[str, object]], argv: Sequence[str],
                    seconds: float) -> str:
    """Return the Table 1 reproduction as a Markdown page (command, settings, table, notes)."""
    first = next(iter(results.values())) if results else {}
    lines = ['# Table 1 reproduction (pegflex_lab sweep)', '',
             'Generated by (from the workspace root, after `source install/setup.bash`):', '',
             '```bash', 'ros2run pegflex_lab sweep ' + ' '.join(str(a) for a in argv), '```',
             '', f'Settings: grid {first.get("grid")}^3 control points per object over the box '
             f'{first.get("cp_box")} (x, z, pitch), collision path '
             f'`{first.get("collision_path")}`, '
             f'{first.get("links")} chain links, {first.get("samples")} poses per trajectory, '
             f'beam model `{first.get("beam_model")}`; run time {seconds:.1f} s.', '',
             'Counts of control points: collision (every failure: contact with the plate, or the '
             "tip never at depth) and successes by minimal clearance [mm]. The paper's counts "
             '(Table 1, 8000 control points per object) are beside.', '',
             markdown_table(results), '',
             '| object | success rate | mean clearance of successes [mm] |', '|---|---:|---:|']
    for name, e in results.items():
        lines.append(f'| {name} | {100 * float(e["success_rate"]):.1f} % | '
                     f'{1e3 * float(e["mean_clearance_success"]):.2f} |')
    lines += ['', notes(results), '']
    return '\n'.join(lines)
