# SPDX-License-Identifier: Apache-2.0
"""Table 1 style counts, their text and JSON forms, and the Fig. 7 style plot (ROS-free)."""

from typing import Dict, Mapping, Optional

import numpy as np

#: Table 1 of the paper (8000 control points per object): collision, 0-2, 2-4, > 4 mm.
PAPER_TABLE1 = {
    'strip_80': (6899, 258, 288, 555),
    'strip_60': (4711, 416, 524, 2349),
    'strip_40': (3418, 678, 1267, 2637),
}

BUCKETS = ('collision', 'clear_0_2', 'clear_2_4', 'clear_gt_4')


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
        ax.set_xlabel('cp x')
        ax.set_ylabel('cp z')
        ax.set_zlabel('cp pitch')
        ax.set_title(f'{name}: {int(ok.sum())} successes')
        fig.colorbar(art, ax=ax, shrink=0.6, label='min clearance [mm]')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
