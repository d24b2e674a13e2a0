# SPDX-License-Identifier: Apache-2.0
"""Cold starts of both layouts: every scan, model, features and outcome in the bag, no fallback."""

import subprocess

from conftest import ros_executable
import pytest

pytestmark = pytest.mark.dds


def test_each_layout_starts_cold_and_loses_nothing(tmp_path):
    # pegflex_bringup.cold_start checks each run (the bag holds every object's scan, model,
    # features and outcome; no cell_status says fallback) and exits 1 on any miss. One run
    # per layout here; `cold_start --runs 10` is the repeated check (docs/benchmarks).
    page = tmp_path / 'cold_start.md'
    run = subprocess.run([ros_executable('pegflex_bringup', 'cold_start'), '--runs', '1',
                          '--objects', 'strip_40', 'strip_80', '--report', str(page),
                          '--workdir', str(tmp_path / 'runs')],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert 'cell: 1 of 1 cold starts passed; processes: 1 of 1 cold starts passed' in run.stdout
    rows = [line for line in page.read_text().splitlines() if line.startswith('| cell |')
            or line.startswith('| processes |')]
    assert len(rows) == 2 and all(r.endswith('| 0 | pass |') for r in rows), rows
    for row in rows:    # scans, models, features, outcomes: both objects
        assert row.split(' | ')[3:7] == ['2', '2', '2', '2'], row
    logs = ''.join(p.read_text() for p in (tmp_path / 'runs').glob('*.log'))
    assert logs.count('warmed up in') == 4     # deformation_node and feature_node, each layout
    assert 'fallback' not in logs


def test_cold_start_refuses_a_bad_run_count():
    run = subprocess.run([ros_executable('pegflex_bringup', 'cold_start'), '--runs', '0'],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and '--runs must be at least 1, got 0' in run.stderr
