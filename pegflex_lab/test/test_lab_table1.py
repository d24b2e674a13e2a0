# SPDX-License-Identifier: Apache-2.0
"""The Table 1 sensitivity study: its rows are the sweep's, its choice minimises its distance."""

import dataclasses
import json
import subprocess

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_lab.report import BUCKETS, counts, PAPER_TABLE1
from pegflex_lab.sweep import sweep
from pegflex_lab.table1 import _prepare, evaluate, QUICK_GRID, settings_of, STRIPS, Table1Setting
from pegflex_sim.evaluate import control_points, evaluate_fast, SweepSettings
import pytest


def test_holes_and_windows_at_once_judge_as_evaluate_fast():
    geometry, setting = load(), Table1Setting(height=0.005, box=1.5)
    cps = control_points(5, setting.cp_box())
    prepared = _prepare('strip_60', setting, geometry)
    holes, windows = (0.012, 0.016), (-0.005, 0.0, 0.005)
    many = evaluate(prepared, cps, [geometry.with_overrides({'hole_height': h}) for h in holes],
                    windows)
    assert many.sum(axis=2).tolist() == [[len(cps)] * len(windows)] * len(holes)
    for i, hole in enumerate(holes):
        for j, window in enumerate(windows):
            one = dataclasses.replace(prepared,
                                      geometry=geometry.with_overrides({'hole_height': hole}),
                                      settings=SweepSettings(target_depth=window))
            c = counts(*evaluate_fast(one, cps))
            assert many[i, j].tolist() == [c[b] for b in BUCKETS], (hole, window)


def test_p0_height_raises_the_planners_p0_and_standoff_moves_it():
    geometry = load()
    base = _prepare('strip_80', Table1Setting(), geometry).start
    high = _prepare('strip_80', Table1Setting(height=0.005), geometry).start
    assert np.allclose(high - base, [0.0, 0.005, 0.0], atol=1e-12)
    far = _prepare('strip_80', Table1Setting(standoff=0.5), geometry).start
    assert far[0] < base[0] and abs(far[2] - base[2]) < 1e-9  # further back, same pitch


def test_quick_table1_run(ros_exe, tmp_path):
    run = subprocess.run([ros_exe('pegflex_lab', 'table1'), '--quick', '--out', str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    data = json.loads((tmp_path / 'table1' / 'results.json').read_text())
    rows, n = data['rows'], data['cp_grid'] ** 3
    grid = [dataclasses.asdict(s) for s in settings_of(QUICK_GRID)]
    assert [r['setting'] for r in rows] == grid
    paper = {k: np.asarray(v, dtype=float) / sum(v) for k, v in PAPER_TABLE1.items()}
    for r in rows:
        assert list(r['strips']) == list(STRIPS)
        for name, e in r['strips'].items():
            assert sum(e[b] for b in BUCKETS) == e['total'] == n
            assert 0.0 <= e['success'] <= 1.0
            assert e['success'] == pytest.approx(1.0 - e['collision'] / n)
        # the stated distance, recomputed from the counts
        d = max(abs(e['success'] - (1.0 - paper[k][0])) for k, e in r['strips'].items())
        assert r['distance'] == pytest.approx(d)
    # the chosen setting minimises (distance, tie-break) over every row
    best = data['closest']
    key = min((r['distance'], r['bin_l1']) for r in rows)
    assert (best['distance'], best['bin_l1']) == pytest.approx(key)
    assert best['goal_met'] == (best['distance'] <= data['goal'])
    chosen = next(r for r in rows if r['setting'] == best['setting'])
    for name, e in chosen['strips'].items():
        res = best['residuals'][name]
        assert res['success'] == pytest.approx(e['success'] - (1.0 - paper[name][0]))
        assert res['counts']['collision'] == round(8000 * e['collision'] / n) - \
            PAPER_TABLE1[name][0]
    # of the rows that meet the goal, the per-bin choice has the smallest bin_l1
    meeting = [r['bin_l1'] for r in rows if r['distance'] <= data['goal']]
    assert (data['closest_bins'] is None) == (not meeting)
    if meeting:
        assert data['closest_bins']['bin_l1'] == pytest.approx(min(meeting))
        assert data['closest_bins']['distance'] <= data['goal']
    # the reachable range is the rows' range
    for name, e in data['reach'].items():
        f = [r['strips'][name]['success'] for r in rows]
        assert (e['low'], e['high']) == (min(f), max(f))
    # the cell's default setting is the plain sweep's, count for count
    default = [r for r in rows if r['default']]
    assert len(default) == 1 and default[0]['setting'] == dataclasses.asdict(Table1Setting())
    plain = sweep(list(STRIPS), data['cp_grid'], state=str(tmp_path / 'state'), jobs=1,
                  progress=False, log=lambda _: None)
    for name in STRIPS:
        assert [default[0]['strips'][name][b] for b in BUCKETS] == \
            [plain[name]['summary'][b] for b in BUCKETS], name
    page = (tmp_path / 'table1.md').read_text()
    assert data['commit'] in page and chosen['label'] in page and data['verdict'] in page
