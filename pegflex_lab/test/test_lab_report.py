# SPDX-License-Identifier: Apache-2.0
"""``report --quick``: every part of docs/report.md on a small grid, via the installed command."""

import json
import subprocess

import pytest

SECTIONS = ('## Table 2', '## Table 1', '## The stand-in for the real cell',
            '## Success against object length', '## Two-step learning',
            '## Transfer to objects never learned on', '## Closing the loop',
            '## The dynamic chain', '## Does the learning matter?', '## Benchmarks')


@pytest.fixture(scope='module')
def quick_report(tmp_path_factory):
    from conftest import ros_executable
    out = tmp_path_factory.mktemp('report')
    bench = out / 'bench'
    bench.mkdir()
    (bench / 'x.md').write_text('# X benchmark\n\nDate: today\n\n| a |\n|---|\n| 1 |\n')
    run = subprocess.run([ros_executable('pegflex_lab', 'report'), '--quick', '--out', str(out),
                          '--benchmarks', str(bench), '--jobs', '2',
                          '--studies', 'fixed-p0-0.5-low'],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    return out, json.loads((out / 'report' / 'results.json').read_text())


def test_report_writes_every_section_and_figure(quick_report):
    out, _ = quick_report
    page = (out / 'report.md').read_text()
    for section in SECTIONS:
        assert section in page, section
    assert 'QUICK run' in page and '### X benchmark' in page
    # the learning study ran first; its pooled figures are read from its results.json
    study = json.loads((out / 'study' / 'fixed-p0-0.5-low' / 'results.json').read_text())
    assert '### Task setting `fixed-p0-0.5-low`' in page and '(study-fixed-p0-0.5-low.md)' in page
    two = study['independent']['pooled_inside']['two_step']
    assert f'({two["successes"]}/{two["trials"]})' in page
    for png in ('fig7.png', 'success_vs_length.png', 'systematic_e.png'):
        data = (out / 'report' / png).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 5000, png


def _rates(node):
    if isinstance(node, dict):
        if {'successes', 'n', 'low', 'high'} <= set(node):
            yield node
        for value in node.values():
            yield from _rates(value)
    elif isinstance(node, list):
        for value in node:
            yield from _rates(value)


def test_report_figures_are_consistent(quick_report):
    _, results = quick_report
    rates = list(_rates({k: v for k, v in results.items() if not k.startswith('dynamic/')}))
    assert len(rates) > 20
    for r in rates:
        # --quick: 12 trials each; the systematic error alone is one deterministic trial
        assert r['n'] in (1, 12) and 0 <= r['successes'] <= r['n']
        assert r['low'] <= r['rate'] <= r['high']
    unseen = {}
    for key in [k for k in results if k.startswith('transfer/')]:
        unseen.update(results[key]['objects'])
    assert {'strip_70', 'holed_75'} <= set(unseen)
    assert unseen['holed_75']['source'].endswith('holed_75.stl')  # from a mesh file
    assert set(unseen['strip_70']['rates']) == {'learned', 'straight', 'nearest', 'camera'}
    sensitivity = results['sensitivity']['rates']
    assert [k for k, r in sensitivity.items() if r['n'] == 1] == ['youngs_modulus (systematic)']
    summary = results['table1']['summary']
    assert set(summary) == {'strip_40', 'strip_60', 'strip_80'}


def test_dynamic_headline_is_paired_with_the_quasi_static_trials(quick_report):
    out, results = quick_report
    dynamic = {}
    for key in [k for k in results if k.startswith('dynamic/')]:
        dynamic.update(results[key]['objects'])
    unseen = {}
    for key in [k for k in results if k.startswith('transfer/')]:
        unseen.update(results[key]['objects'])
    assert set(dynamic) == set(unseen)
    inside = [name for name, v in unseen.items() if v['inside']]
    assert 'strip_70' in inside
    for name, v in dynamic.items():
        assert v['inside'] == unseen[name]['inside']
        if not v['inside']:
            assert 'rates' not in v
            continue
        for method in ('learned', 'camera'):
            trials = v['trials'][method]
            assert [len(t) for t in trials.values()] == [2] * 4  # --quick: 2 draws
            rate, static = v['rates'][method], v['static'][method]
            assert rate['n'] == static['n'] == 2
            assert rate['successes'] == sum(trials['dynamic_success'])
            assert static['successes'] == sum(trials['static_success'])
            assert v['agree'][method] == sum(
                a == b for a, b in zip(trials['dynamic_success'], trials['static_success']))
            # the first draws of the transfer's stream: its quasi-static outcomes, paired
            assert static['successes'] <= unseen[name]['rates'][method]['successes']
    page = (out / 'report.md').read_text()
    assert 'learned, *dynamic* (2 draws per object' in page
    assert 'camera, *dynamic* (2 draws per object' in page


def test_report_refuses_bad_dynamic_trials(tmp_path):
    from conftest import ros_executable
    run = subprocess.run([ros_executable('pegflex_lab', 'report'), '--quick', '--out',
                          str(tmp_path), '--dynamic-trials', '0'], capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 2 and '--dynamic-trials must be an integer >= 1' in run.stderr


def test_two_step_and_camera_recover_a_systematic_error(quick_report):
    # strip_80 in a cell whose strips are 20 % stiffer than the catalogue says: the simulation
    # density's cp often fails; learning on the stand-in and the camera's correction do not
    _, results = quick_report
    two = results['two_step/bias+0.20']['objects']['strip_80']
    loop = results['closed_loop/bias+0.20']['objects']['strip_80']
    assert two['after']['successes'] > two['before']['successes']
    assert loop['with']['successes'] > loop['without']['successes']
    assert loop['tip_error_after_m'] < 0.5 * loop['tip_error_before_m']


def test_render_rewrites_the_page_from_stored_results(quick_report):
    from conftest import ros_executable
    out, results = quick_report
    bench = out / 'bench2'
    bench.mkdir()
    (bench / 'y.md').write_text('# Y benchmark\n\nDate: later\n')
    before = (out / 'report.md').read_text()
    run = subprocess.run([ros_executable('pegflex_lab', 'report'), '--render', '--out', str(out),
                          '--benchmarks', str(bench)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    after = (out / 'report.md').read_text()
    assert '### Y benchmark' in after and '### X benchmark' not in after
    assert before.split('## Benchmarks')[0] == after.split('## Benchmarks')[0]  # same run
    missing = subprocess.run([ros_executable('pegflex_lab', 'report'), '--render', '--out',
                              str(out / 'nowhere')], capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and 'results.json' in missing.stderr


def test_table1_notes_quote_the_run_not_typed_figures():
    from pegflex_lab.report import notes

    def entry(rate, collision, z0, pitch0):
        return {'success_rate': rate, 'collision': collision, 'total': 100,
                'start': [0.5, z0, pitch0], 'end': [0.6, 0.35, 0.0]}

    text = notes({'strip_40': entry(0.2, 80, 0.349, 0.10), 'strip_60': entry(0.5, 50, 0.34, 0.3),
                  'strip_80': entry(0.9, 10, 0.33, 0.6)}).replace('\n', ' ')
    assert 'does not hold here (strip_40 20.0 %, strip_60 50.0 %, strip_80 90.0 %)' in text
    assert 'For strip_40, P1 - P0 is 1.0 mm in z and 5.7 degrees in pitch; 80 of 100 cps fail.' \
        in text
    ok = notes({'strip_40': entry(1.0, 0, 0.3495, 0.05),
                'strip_80': entry(0.2, 80, 0.33, 0.6)}).replace('\n', ' ')
    assert 'holds here' in ok and 'every cp of the box succeeds' in ok


def test_benchmark_pages_are_copied_and_history_pages_only_linked(tmp_path):
    from pegflex_lab.paper_report import _benchmarks
    bench = tmp_path / 'benchmarks'
    bench.mkdir()
    (bench / 'inserts.md').write_text('# Inserts\n\n| a | b |\n|---|---|\n| 1 | 2 |\n')
    (bench / 'learning_history.md').write_text('# Earlier runs\n\n| old | 9.99 |\n')
    text = _benchmarks(str(bench), str(tmp_path))
    assert '### Inserts ([inserts.md](benchmarks/inserts.md))' in text and '| 1 | 2 |' in text
    assert '([learning_history.md](benchmarks/learning_history.md))' in text
    assert '9.99' not in text                    # an earlier run's figure is not on the page
