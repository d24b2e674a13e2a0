# SPDX-License-Identifier: Apache-2.0
"""Task settings: one P0 for the sweep and the stand-in, and a store kept to its setting."""

import subprocess

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_lab.evaluation import store_task
from pegflex_lab.standin import StandIn
from pegflex_lab.sweep import sweep
from pegflex_lab.task import task
from pegflex_sim.objects import resolve
import pytest


def test_the_stand_in_and_the_sweep_start_from_the_settings_p0(tmp_path):
    fixed = task('fixed-p0-0.5-low')
    si = StandIn(resolve('strip_60'), load(), task=fixed)
    free = float(si.section.free_length)
    assert si.nominal.start == pytest.approx(fixed.start(free, si.geometry))
    levelled = StandIn(resolve('strip_60'), load())
    assert levelled.nominal.start[2] != pytest.approx(0.5)  # the planner's own P0
    assert np.allclose(levelled.nominal.end, si.nominal.end)  # P1 is the planner's in both
    swept = sweep(['strip_60'], grid=2, store=str(tmp_path / 's.sqlite'), jobs=1,
                  progress=False, log=lambda _: None, task='fixed-p0-0.5-low')
    assert swept['strip_60']['obj'].start == pytest.approx(si.nominal.start)


def test_a_store_keeps_to_its_setting(tmp_path, ros_exe):
    store = str(tmp_path / 'fixed.sqlite')
    sweep(['strip_40'], grid=2, store=store, jobs=1, progress=False, log=lambda _: None,
          task='fixed-p0-0.3')
    assert store_task(store) == 'fixed-p0-0.3'
    with pytest.raises(ValueError, match="task setting 'fixed-p0-0.3', not 'tip-levelled'"):
        sweep(['strip_40'], grid=2, store=store, jobs=1, progress=False, log=lambda _: None)
    run = subprocess.run([ros_exe('pegflex_lab', 'evaluate'), '--objects', 'strip_40',
                          '--density', store, '--no-progress'], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 2 and '--task fixed-p0-0.3' in run.stderr
    bad = subprocess.run([ros_exe('pegflex_lab', 'evaluate'), '--objects', 'strip_40',
                          '--task', 'sideways'], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and 'unknown task setting' in bad.stderr
