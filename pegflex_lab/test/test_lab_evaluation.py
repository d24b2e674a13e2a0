# SPDX-License-Identifier: Apache-2.0
"""evaluate: the fixed-cp baseline, the conditions on paired trials, the command's JSON."""

import json
import subprocess

import numpy as np
from pegflex_lab.evaluation import best_fixed_cp, CONDITIONS, pool
from pegflex_learning.store import ExperienceArrays
import pytest


def _arrays(rows):
    """Experiences from rows (object, cp, success, clearance)."""
    n = len(rows)
    return ExperienceArrays(np.array([r[0] for r in rows]), np.zeros((n, 2)),
                            np.array([r[1] for r in rows], dtype=np.float64),
                            np.array([r[2] for r in rows]),
                            np.array([r[3] for r in rows], dtype=np.float64),
                            np.array(['sim'] * n), np.zeros(n))


def test_fixed_cp_is_the_one_that_succeeds_on_most_objects_then_clears_most():
    a, b, c = (0.1, 0.2, 0.3), (0.5, 0.5, 0.5), (0.9, 0.9, 0.9)
    rows = [('o1', a, True, 0.009), ('o2', a, True, 0.009), ('o3', a, False, 0.0),
            ('o1', b, True, 0.001), ('o2', b, True, 0.001), ('o3', b, True, 0.001),
            ('o1', c, True, 0.002), ('o2', c, True, 0.002), ('o3', c, True, 0.002)]
    cp, wins, objects = best_fixed_cp(_arrays(rows))
    assert (wins, objects) == (3, 3)
    assert cp == pytest.approx(c)  # b and c succeed everywhere; c clears more
    # a cp not tried on every object is no fixed baseline
    only = [('o1', a, True, 0.009), ('o2', b, True, 0.001)]
    with pytest.raises(ValueError, match='every training object'):
        best_fixed_cp(_arrays(only))


def test_pool_sums_trials_and_gives_wilson_bounds():
    objects = [{'conditions': {'sim': {'successes': 9, 'trials': 10, 'clearance_m': 0.002},
                               'straight': {'successes': 1, 'trials': 10,
                                            'clearance_m': 0.0}}},
               {'conditions': {'sim': {'successes': 10, 'trials': 10, 'clearance_m': 0.004},
                               'straight': {'successes': 0, 'trials': 10,
                                            'clearance_m': 0.0}}}]
    pooled = pool(objects)
    assert pooled['sim']['successes'] == 19 and pooled['sim']['trials'] == 20
    assert pooled['sim']['low'] < 0.95 < pooled['sim']['high'] <= 1.0
    assert pooled['straight']['rate'] == pytest.approx(0.05)
    assert pooled['sim']['clearance_m'] == pytest.approx(0.003)


def test_evaluate_quick_on_the_independent_truth_writes_every_condition(ros_exe, tmp_path):
    out = tmp_path / 'eval.json'
    proc = subprocess.run([ros_exe('pegflex_lab', 'evaluate'), '--quick', '--trials', '3',
                           '--objects', 'strip_70', 'strip_40', '--json', str(out),
                           '--no-progress'], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result['truth'] == 'independent' and result['quick']
    assert list(result['objects']) == ['strip_70', 'strip_40']
    fixed = {tuple(o['conditions']['fixed_cp']['cp']) for o in result['objects'].values()}
    assert len(fixed) == 1  # one cp for every object: it ignores the features
    for obj in result['objects'].values():
        assert set(obj['conditions']) == {'sim', 'fixed_cp', 'nearest', 'straight', 'camera'}
        for m, r in obj['conditions'].items():
            assert r['trials'] == 3 and 0 <= r['successes'] <= 3
            assert r['low'] <= r['rate'] <= r['high']
    assert result['objects']['strip_40']['nearest'] == 'strip_40'
    for m in ('sim', 'fixed_cp', 'nearest', 'straight', 'camera'):
        assert result['pooled'][m]['trials'] == 6
    assert set(result['pooled']) <= set(CONDITIONS)
    assert 'pooled' in proc.stdout and 'strip_70' in proc.stdout


def test_evaluate_refuses_bad_arguments_with_one_line(ros_exe, tmp_path):
    exe = ros_exe('pegflex_lab', 'evaluate')
    bad = subprocess.run([exe, '--objects', 'strip_999'], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and 'unknown object' in bad.stderr
    missing = subprocess.run([exe, '--objects', 'strip_40', '--density',
                              str(tmp_path / 'nope.npz')], capture_output=True, text=True,
                             timeout=120)
    assert missing.returncode == 2 and 'does not exist' in missing.stderr


def test_study_quick_writes_the_page_and_the_pooled_results(ros_exe, tmp_path):
    proc = subprocess.run([ros_exe('pegflex_lab', 'study'), '--quick', '--out', str(tmp_path),
                           '--task', 'fixed-p0-0.5-low'],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    page = (tmp_path / 'study-fixed-p0-0.5-low.md').read_text()
    assert '--quick' in page and '## Goals' in page and '${' not in page
    assert 'fixed P0, pitch 0.5 rad' in page and 'Two-step learning on the independent' in page
    results = json.loads((tmp_path / 'study' / 'fixed-p0-0.5-low' / 'results.json')
                         .read_text())
    assert results['meta']['task'] == 'fixed-p0-0.5-low'
    two = results['two_step']  # 4 cps per training object (8 with --quick) on the truth
    assert two['experiences'] == 4 * 8 and 0 <= two['successes'] <= two['experiences']
    for truth, conditions in (('independent', CONDITIONS),
                              ('model', set(CONDITIONS) - {'two_step', 'two_step_supported'})):
        pooled = results[truth]['pooled']
        assert set(pooled) == set(conditions)
        for m in conditions:
            r = pooled[m]
            assert r['trials'] == 2 * 3 and 0 <= r['successes'] <= r['trials']
            assert 0.0 <= r['low'] <= r['rate'] <= r['high'] <= 1.0
        for obj in results[truth]['objects'].values():
            assert obj['task'] == 'fixed-p0-0.5-low'
            assert obj['source'].endswith('.stl')  # the held-out set is read from mesh files
    sigma = results['spacing']['sigma_o']
    for obj in results['independent']['objects'].values():
        # two-step where a training object with a success on the truth is within sigma_o,
        # the simulation density elsewhere: the same cp, so the same paired trials' outcome
        sup = obj['conditions']['two_step_supported']
        near = sup['supporter_distance'] is not None and sup['supporter_distance'] <= sigma
        assert sup['density'] == ('two_step' if near else 'sim')
        assert sup['cp'] == obj['conditions'][sup['density']]['cp']
        assert sup['successes'] == obj['conditions'][sup['density']]['successes']
    assert len(results['table2']) == 4 and results['table2'][2]['measured_mm'] == 29.25
    # a draw kept as retired beside the results is on the page again after --render
    retired = tmp_path / 'study' / 'fixed-p0-0.5-low' / 'retired'
    retired.mkdir()
    (retired / 'seed-31.json').write_text(json.dumps(results))
    again = subprocess.run([ros_exe('pegflex_lab', 'study'), '--render', '--out', str(tmp_path),
                            '--task', 'fixed-p0-0.5-low'], capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stderr
    page = (tmp_path / 'study-fixed-p0-0.5-low.md').read_text()
    assert '## Every held-out draw' in page and '(retired)' in page and '(this run)' in page
    assert '${' not in page
    missing = subprocess.run([ros_exe('pegflex_lab', 'study'), '--render', '--out',
                              str(tmp_path / 'none')], capture_output=True, text=True,
                             timeout=120)
    assert missing.returncode == 2 and 'needs' in missing.stderr
    assert all(r['fem_sag_mm'] > 0.0 for r in results['gap'])
