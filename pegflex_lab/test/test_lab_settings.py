# SPDX-License-Identifier: Apache-2.0
"""The settings search: every setting and choice reported, grid choices bounded by the oracle."""

import json
import subprocess

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_executor.trajectory import TrajectoryLimits
from pegflex_lab.settings import SETTINGS
from pegflex_lab.task import task, TaskSetting
import pytest


def test_fixed_p0_puts_the_straight_tip_standoff_in_front_of_the_hole():
    geometry, limits = load(), TrajectoryLimits()
    p0 = TaskSetting('x', 'x', start_pitch=0.5, start_dz=-0.02).start(0.06, geometry, limits)
    tip_x = p0[0] + 0.06 * np.cos(p0[2])
    assert abs(tip_x - (geometry.hole_x - limits.standoff * 0.06)) < 1e-12
    assert p0[1] == geometry.hole_z - 0.02 and p0[2] == 0.5
    assert task('tip-levelled').start(0.06, geometry, limits) is None  # the planner's P0
    assert task('hole-8mm').geometry(geometry).hole_height == 0.008
    with pytest.raises(ValueError, match='fixed-p0-0.5-low'):  # the message lists the keys
        task('fixed')


def test_quick_settings_run_writes_every_setting(ros_exe, tmp_path):
    run = subprocess.run([ros_exe('pegflex_lab', 'settings'), '--quick', '--out', str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    data = json.loads((tmp_path / 'settings' / 'results.json').read_text())
    assert [r['setting'] for r in data['results']] == [s.name for s in SETTINGS]
    for r in data['results']:
        h = r['held_out']
        assert set(h) == {'oracle', 'fixed_cp', 'nearest', 'learned'}
        # the fixed and the nearest object's cp are cps of the grid: never above the oracle
        assert h['fixed_cp']['inserted'] <= h['oracle']['inserted']
        assert h['nearest']['inserted'] <= h['oracle']['inserted']
    page = (tmp_path / 'settings.md').read_text()
    assert all(s.name in page for s in SETTINGS) and data['commit'] in page
