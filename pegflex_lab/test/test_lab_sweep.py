# SPDX-License-Identifier: Apache-2.0
"""The sweep executable: tiny grids, the store, JSON, resume, bad input, Dask on loopback."""

import json
import os
from pathlib import Path
import socket
import subprocess
import sys
import time

import numpy as np
from pegflex_learning.store import ExperienceStore
import pytest

STRIPS = ['strip_80', 'strip_60', 'strip_40']


def run(exe, *args, timeout=240):
    return subprocess.run([exe, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def table(path):
    return json.loads(Path(path).read_text())


def test_sweep_small_grid_store_json_png_and_resume(ros_exe, tmp_path):
    exe = ros_exe('pegflex_lab', 'sweep')
    store, out, png = tmp_path / 'exp.db', tmp_path / 't1.json', tmp_path / 'fig7.png'
    args = ['--objects', *STRIPS, '--grid', 4, '--store', store, '--json', out, '--png', png,
            '--chunk', 16]
    first = run(exe, *args)
    assert first.returncode == 0, first.stderr
    assert 'strip_80' in first.stdout and 'collision' in first.stdout
    assert 'sweep [' in first.stderr  # the progress bar
    counts = table(out)
    assert set(counts) == set(STRIPS)
    for entry in counts.values():
        assert entry['collision'] + entry['clear_0_2'] + entry['clear_2_4'] + \
            entry['clear_gt_4'] == 64
    rate = {n: 1.0 - counts[n]['collision'] / 64 for n in STRIPS}
    assert rate['strip_40'] >= rate['strip_60'] >= rate['strip_80']
    assert png.stat().st_size > 10000
    s = ExperienceStore(str(store))
    try:
        assert s.count() == 3 * 64
        assert s.count(success=True) == sum(64 - counts[n]['collision'] for n in STRIPS)
        assert s.objects() == sorted(STRIPS)
    finally:
        s.close()
    # a run with the same arguments finds everything done and stores nothing twice
    again = run(exe, *args)
    assert again.returncode == 0, again.stderr
    assert 'all chunks already done' in again.stderr
    assert table(out) == counts
    # lose some chunks (as if interrupted): only those run again, with the same result
    state = Path(str(store) + '.sweep')
    lost = sorted(state.glob('strip_60-*/chunk_*.npz'))[:2]
    for chunk in lost:
        chunk.unlink()
    resumed = run(exe, *args)
    assert resumed.returncode == 0, resumed.stderr
    assert '2 chunk(s) to run' in resumed.stdout
    assert table(out) == counts
    s = ExperienceStore(str(store))
    try:
        assert s.count() == 3 * 64
    finally:
        s.close()


def test_sweep_interrupted_continues_where_it_stopped(ros_exe, spawn, tmp_path):
    exe = ros_exe('pegflex_lab', 'sweep')
    state = tmp_path / 'state'
    args = ['--objects', 'strip_60', '--grid', 8, '--collision', 'pybullet', '--jobs', 1,
            '--chunk', 8, '--state', state, '--json', tmp_path / 'a.json']
    # a time-boxed run stops after its chunks, stores nothing and says what is left
    boxed = run(exe, *args, '--max-chunks', 5)
    assert boxed.returncode == 0, boxed.stderr
    assert '5 chunk(s) done, 59 left' in boxed.stdout
    assert len(list(state.glob('*/chunk_*.npz'))) == 5
    assert not (tmp_path / 'a.json').exists()
    # SIGINT at whatever point the run has reached (the machine's load decides how far): the
    # chunks saved so far are whole and the next run does exactly the others
    proc = spawn(exe, *args)
    proc.wait_for_output('chunk(s) to run', timeout=120)
    proc.stop()
    saved = sorted(state.glob('*/chunk_*.npz'))
    for chunk in saved:
        with np.load(chunk) as data:
            assert data['success'].shape == (8,)
    done = len(saved)
    assert 5 <= done <= 64
    rest = run(exe, *args)
    assert rest.returncode == 0, rest.stderr
    assert (f'{64 - done} chunk(s) to run' in rest.stdout if done < 64 else
            'all chunks already done' in rest.stderr)
    fast = run(exe, '--objects', 'strip_60', '--grid', 8, '--state', tmp_path / 'fast',
               '--json', tmp_path / 'b.json')
    assert fast.returncode == 0, fast.stderr
    a, b = table(tmp_path / 'a.json')['strip_60'], table(tmp_path / 'b.json')['strip_60']
    assert a['collision'] == b['collision']


def test_sweep_bad_objects_get_a_clear_error(ros_exe, tmp_path):
    exe = ros_exe('pegflex_lab', 'sweep')
    unknown = run(exe, '--objects', 'strip_999', '--grid', 2, '--state', tmp_path)
    assert unknown.returncode == 2
    assert 'unknown object' in unknown.stderr and 'strip_40' in unknown.stderr
    broken = tmp_path / 'broken.stl'
    broken.write_bytes(b'solid nothing\nthis is not an stl\n')
    bad = run(exe, '--objects', broken, '--grid', 2, '--state', tmp_path)
    assert bad.returncode == 2
    assert 'broken.stl' in bad.stderr
    grid = run(exe, '--objects', 'strip_40', '--grid', 0, '--state', tmp_path)
    assert grid.returncode == 2 and '--grid' in grid.stderr


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.mark.timeout(300)
def test_sweep_on_a_dask_cluster_on_loopback(ros_exe, spawn, tmp_path):
    exe = ros_exe('pegflex_lab', 'sweep')
    port = _free_port()
    address = f'tcp://127.0.0.1:{port}'
    env_python = sys.executable
    spawn(env_python, '-m', 'distributed.cli.dask_scheduler', '--host', '127.0.0.1',
          '--port', port, '--no-dashboard').wait_for_output('Scheduler at', timeout=60)
    for i in range(2):
        spawn(env_python, '-m', 'distributed.cli.dask_worker', address, '--nworkers', 1,
              '--nthreads', 1, '--no-dashboard', '--local-directory', tmp_path / f'w{i}',
              '--name', f'w{i}').wait_for_output('Registered to', timeout=60)
    dask = run(exe, '--objects', 'strip_80', 'strip_40', '--grid', 4, '--chunk', 8,
               '--scheduler', address, '--state', tmp_path / 'dask', '--json',
               tmp_path / 'dask.json')
    assert dask.returncode == 0, dask.stderr
    assert f'Dask {address}' in dask.stdout
    local = run(exe, '--objects', 'strip_80', 'strip_40', '--grid', 4, '--jobs', 1,
                '--state', tmp_path / 'local', '--json', tmp_path / 'local.json')
    assert local.returncode == 0, local.stderr
    d, l_ = table(tmp_path / 'dask.json'), table(tmp_path / 'local.json')
    for name in ('strip_80', 'strip_40'):
        assert {k: d[name][k] for k in ('collision', 'clear_0_2', 'clear_2_4', 'clear_gt_4')} \
            == {k: l_[name][k] for k in ('collision', 'clear_0_2', 'clear_2_4', 'clear_gt_4')}
    assert os.path.isdir(tmp_path / 'dask')


@pytest.mark.timeout(120)
def test_sweep_with_a_wrong_scheduler_address_fails_in_one_line(ros_exe, tmp_path):
    address = f'tcp://127.0.0.1:{_free_port()}'  # nothing listens there
    result = run(ros_exe('pegflex_lab', 'sweep'), '--objects', 'strip_80', '--grid', 2,
                 '--scheduler', address, '--scheduler-timeout', 2, '--no-progress',
                 '--state', tmp_path / 'state', timeout=100)
    assert result.returncode == 1, result.stderr
    assert f'sweep: cannot reach the Dask scheduler {address} within 2 s' in result.stderr
    assert 'Traceback' not in result.stderr


@pytest.mark.timeout(240)
def test_sweep_whose_workers_all_died_fails_in_one_line(ros_exe, spawn, tmp_path):
    """
    The only worker of a real cluster is SIGKILLed while the sweep's chunk waits for it.

    The scheduler is a LocalCluster in this process; the worker a `dask worker --no-nanny`
    process (no nanny to restart it), its one thread held by a task of this test, so the
    sweep's chunk is still queued, not done, when the worker dies.
    """
    import signal
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=0, processes=False, protocol='tcp://', host='127.0.0.1',
                      scheduler_port=0, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        address = cluster.scheduler_address
        worker = spawn(sys.executable, '-m', 'distributed.cli.dask_worker', address,
                       '--no-nanny', '--nthreads', 1, '--no-dashboard',
                       '--local-directory', tmp_path / 'w')
        client.wait_for_workers(1, timeout=60)
        busy = client.submit(time.sleep, 600, pure=False)  # holds the worker's one thread

        def tasks():
            return client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))

        sweep = spawn(ros_exe('pegflex_lab', 'sweep'), '--objects', 'strip_80', '--grid', 2,
                      '--scheduler', address, '--scheduler-timeout', 2, '--no-progress',
                      '--state', tmp_path / 'state')
        deadline = time.monotonic() + 120
        while tasks() < 2 and time.monotonic() < deadline:  # the sweep's chunk is queued
            time.sleep(0.1)
        assert tasks() >= 2, sweep.output()
        worker.stop(signal.SIGKILL)
        code = sweep.popen.wait(120)
        busy.cancel()
    output = sweep.output()
    assert code == 1, output
    assert (f'sweep: no Dask worker left on {address} for 2 s (did they all die?); 1 chunk(s) '
            'not done, the finished ones are saved: run again to continue') in output
    assert 'Traceback' not in output
