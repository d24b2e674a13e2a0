# SPDX-License-Identifier: Apache-2.0
"""density_server over real DDS: poisoned values refused, the store named at start, bad stores."""

import shutil
import sqlite3
import subprocess

import numpy as np
from pegflex_common.qos import SERVICE_QOS
from pegflex_learning.store import ExperienceStore
from pegflex_learning.synthetic import sweep
from pegflex_msgs.msg import ControlPoint
from pegflex_msgs.srv import AddExperience, GetControlPoint, GetDensityInfo
import pytest

pytestmark = pytest.mark.dds
D = 4
OOB = AddExperience.Response.OUT_OF_BOUNDS


def _start(spawn, ros_exe, store, *params):
    args = ['-p', f'store_path:={store}']
    for p in params:
        args += ['-p', p]
    return spawn(ros_exe('pegflex_learning', 'density_server'), '--ros-args', *args)


def _add(features, cp=(0.5, 0.5, 0.5), clearance=0.001, success=True):
    return AddExperience.Request(object_id='strip-0', features=[float(v) for v in features],
                                 control_point=ControlPoint(x=cp[0], z=cp[1], pitch=cp[2]),
                                 success=success, min_clearance=clearance, source='real')


def _answer(query):
    return (query.success, query.control_point.x, query.control_point.z,
            query.control_point.pitch, query.density, query.expected_clearance, query.particles)


def _refusal(proc, path, timeout=30.0):
    """Wait for ``proc`` to exit; return its one line naming ``path`` (non-zero, no traceback)."""
    try:
        code = proc.popen.wait(timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f'density_server still runs after {timeout} s:\n{proc.output()}')
    out = proc.output()
    assert code != 0 and 'Traceback' not in out and 'ready' not in out, out
    lines = [line for line in out.splitlines() if 'refused the store' in line]
    assert len(lines) == 1 and str(path) in lines[0], out
    return lines[0]


def test_poisoned_values_are_refused_and_the_density_is_unchanged(
        spawn, ros_exe, ros_client, tmp_path):
    store = tmp_path / 'p.sqlite'
    data = sweep(objects=2, per_object=400, dimension=D, seed=5)
    with ExperienceStore(str(store)) as s:
        s.add_arrays(data)
    successes = int(data.success.sum())
    server = _start(spawn, ros_exe, store, 'max_clearance:=0.01')
    server.wait_for_output('density_server ready', 30)
    assert (f'store {store}: opened existing store; {len(data)} experiences ({successes} '
            'successful)') in server.output()
    node = ros_client.node
    query = node.create_client(GetControlPoint, '/pegflex/get_control_point',
                               qos_profile=SERVICE_QOS)
    add = node.create_client(AddExperience, '/pegflex/add_experience', qos_profile=SERVICE_QOS)
    info = node.create_client(GetDensityInfo, '/pegflex/get_density_info',
                              qos_profile=SERVICE_QOS)
    f0 = data.features[data.object_id == 'strip-0'][0]
    before = ros_client.call(query, GetControlPoint.Request(features=f0))
    assert before.success, before.message
    poisoned = (
        (_add(f0, cp=(100.0, -100.0, 50.0)), OOB, 'cp.x = 100.0 is outside the search box '
                                                  '[-0.5, 1.5]'),
        (_add(f0, clearance=1e9), OOB, 'min_clearance = 1000000000.0 m is outside [0, 0.01]'),
        (_add(f0, clearance=0.02), OOB, 'min_clearance = 0.02 m'),   # the parameter's bound
        (_add(list(f0[:3]) + [50.0]), OOB, 'features[3] = 50.0 is outside [0, 10.0]'),
        (_add([-0.1] + list(f0[1:])), OOB, 'features[0] = -0.1'),
        (_add(list(f0[:3]) + [float('inf')]), AddExperience.Response.INVALID_ARGUMENT, 'finite'),
        (_add(f0, clearance=-1.0), AddExperience.Response.INVALID_ARGUMENT, '>= 0'),
        (_add(f0[:2]), AddExperience.Response.WRONG_DIMENSION, 'dimension 2'))
    for request, code, text in poisoned:
        r = ros_client.call(add, request, resend=True)  # refused: safe to send again
        assert not r.accepted and r.error_code == code and text in r.message, r.message
        assert r.particles == successes
    after = ros_client.call(query, GetControlPoint.Request(features=f0))
    assert _answer(after) == _answer(before)
    ok = ros_client.call(add, _add(f0, cp=(0.5, 0.6, 0.55), clearance=0.004))
    assert ok.accepted and ok.error_code == AddExperience.Response.NONE, ok.message
    assert ok.particles == successes + 1
    inf = ros_client.call(info, GetDensityInfo.Request())
    assert (inf.experiences, inf.particles) == (len(data) + 1, successes + 1)
    assert server.popen.poll() is None
    with ExperienceStore(str(store)) as s:
        found = s.integrity()
        assert (found.counter, found.rows) == (len(data) + 1, len(data) + 1)
        assert float(s.arrays().min_clearance.max()) <= 0.01


def test_a_typo_is_refused_and_a_new_store_is_created_only_when_asked(spawn, ros_exe,
                                                                      tmp_path):
    store = tmp_path / 'experiencs.sqlite'
    line = _refusal(_start(spawn, ros_exe, store), store)
    assert 'no such store' in line and 'create_store:=true' in line, line
    assert not store.exists()
    server = _start(spawn, ros_exe, store, 'create_store:=true')
    server.wait_for_output('density_server ready', 30)
    line = [x for x in server.output().splitlines() if 'created new empty store' in x]
    assert len(line) == 1 and '[WARN]' in line[0] and str(store) in line[0], server.output()
    assert '0 experiences (0 successful)' in line[0]


def test_stores_it_cannot_use_are_refused_with_one_line(spawn, ros_exe, tmp_path):
    real = tmp_path / 'corrupt.sqlite'
    with ExperienceStore(str(real)) as s:
        s.add_arrays(sweep(objects=2, per_object=300, dimension=15, seed=1))
    data = bytearray(real.read_bytes())
    data[8192:16384] = np.random.default_rng(3).bytes(8192)
    real.write_bytes(bytes(data))
    (tmp_path / 'empty.sqlite').write_bytes(b'')
    (tmp_path / 'noise.sqlite').write_bytes(np.random.default_rng(4).bytes(4096))
    cases = [(tmp_path / 'typo_dir' / 's.sqlite', 'no such store'),
             (tmp_path / 'empty.sqlite', '0 bytes, not a pegflex store'),
             (tmp_path / 'noise.sqlite', 'not an SQLite database'),
             (real, 'malformed'),
             (tmp_path, 'is a directory')]
    procs = [(_start(spawn, ros_exe, path), path, text) for path, text in cases]
    for proc, path, text in procs:
        assert text in _refusal(proc, path)
    assert not (tmp_path / 'typo_dir').exists()
    assert (tmp_path / 'empty.sqlite').stat().st_size == 0


@pytest.mark.skipif(shutil.which('chattr') is None, reason='needs chattr (e2fsprogs)')
def test_a_store_it_cannot_write_is_refused(spawn, ros_exe, tmp_path):
    # tests run as root, where chmod does not stop writes; an immutable file stops root too
    store = tmp_path / 'ro.sqlite'
    ExperienceStore(str(store)).close()
    if subprocess.run(['chattr', '+i', str(store)], capture_output=True).returncode != 0:
        pytest.skip('the file system of tmp_path has no immutable attribute')
    try:
        line = _refusal(_start(spawn, ros_exe, store), store)
        assert 'cannot write' in line
    finally:
        subprocess.run(['chattr', '-i', str(store)], check=True)


def test_rows_lost_behind_the_counter_are_reported_with_both_numbers(spawn, ros_exe, tmp_path):
    store = tmp_path / 'lost.sqlite'
    data = sweep(objects=2, per_object=50, dimension=D, seed=2)
    with ExperienceStore(str(store)) as s:
        s.add_arrays(data)
    db = sqlite3.connect(str(store))       # lose rows the way a damaged WAL does
    db.execute('DELETE FROM experiences WHERE id > 44')
    db.commit()
    db.close()
    line = _refusal(_start(spawn, ros_exe, store), store)
    assert '100 experiences were acknowledged, 44 are stored (56 lost)' in line
    assert 'accept_loss:=true' in line
    server = _start(spawn, ros_exe, store, 'accept_loss:=true')
    server.wait_for_output('density_server ready', 30)
    errors = [x for x in server.output().splitlines() if '[ERROR]' in x]
    assert len(errors) == 1 and '100 experiences were acknowledged, 44 are stored' in errors[0]
    assert 'opened existing store; 44 experiences' in server.output()


@pytest.mark.parametrize('override, reason', [
    ('weighting:=bogus', "weighting 'bogus' is not one of clearance, equal"),
    ('cp_lower:=[0.0, 0.0]',
     'cp_lower [0.0, 0.0] / cp_upper [1.5, 1.5, 1.5]: search box bounds must be 3 values'),
    ('sigma_p:=0.0', 'Parameter sigma_p out of range'),
])
def test_a_bad_start_up_parameter_is_one_fatal_line_and_exit_2(spawn, ros_exe, tmp_path,
                                                               override, reason):
    server = spawn(ros_exe('pegflex_learning', 'density_server'), '--ros-args',
                   '-p', f'store_path:={tmp_path / "new.sqlite"}', '-p', 'create_store:=true',
                   '-p', override)
    assert server.popen.wait(60) == 2, server.output()
    fatal = [line for line in server.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and 'invalid start-up parameter: ' in fatal[0], fatal
    assert reason in fatal[0]
    assert 'Traceback' not in server.output()
    assert not (tmp_path / 'new.sqlite').exists()  # refused before the store is touched
