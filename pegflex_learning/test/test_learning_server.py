# SPDX-License-Identifier: Apache-2.0
"""density_server over real DDS: answers, rejections, bursts, concurrent clients, durability."""

import os
from pathlib import Path
import re
import signal
import time

from conftest import wait_until
import numpy as np
from pegflex_common.qos import SERVICE_QOS
from pegflex_learning.density import CompoundKDE, DensityConfig
from pegflex_learning.sparse import compress
from pegflex_learning.store import ExperienceStore
from pegflex_learning.synthetic import many_objects, sweep
from pegflex_msgs.msg import ControlPoint
from pegflex_msgs.srv import AddExperience, GetControlPoint, GetDensityInfo
import pytest

pytestmark = pytest.mark.dds
CLIENT = str(Path(__file__).resolve().parent / 'learning_client.py')
D = 4


def _server(spawn, ros_exe, store, *params):
    args = ['-p', f'store_path:={store}', '-p', 'create_store:=true']
    for p in params:
        args += ['-p', p]
    proc = spawn(ros_exe('pegflex_learning', 'density_server'), '--ros-args', *args)
    proc.wait_for_output('density_server ready', 30)
    return proc


def _add(object_id, features, cp=(0.5, 0.5, 0.5), success=True, clearance=0.001,
         source='sim'):
    return AddExperience.Request(object_id=object_id, features=[float(v) for v in features],
                                 control_point=ControlPoint(x=cp[0], z=cp[1], pitch=cp[2]),
                                 success=success, min_clearance=clearance, source=source)


def _clients(ros_client):
    node = ros_client.node
    add = node.create_client(AddExperience, '/pegflex/add_experience', qos_profile=SERVICE_QOS)
    # an add without features is refused (nothing stored): sent until answered, so the
    # server has matched this client before the tests' adds, which go once
    assert not ros_client.matched(add, AddExperience.Request(object_id='probe')).accepted
    return (node.create_client(GetControlPoint, '/pegflex/get_control_point',
                               qos_profile=SERVICE_QOS),
            add,
            node.create_client(GetDensityInfo, '/pegflex/get_density_info',
                               qos_profile=SERVICE_QOS))


def _prefill(path, n_per_object=1500):
    data = sweep(objects=2, per_object=n_per_object, dimension=D, seed=4)
    with ExperienceStore(str(path)) as store:
        store.add_arrays(data)
    return data


def test_server_answers_and_rejects(spawn, ros_exe, ros_client, tmp_path):
    _server(spawn, ros_exe, tmp_path / 's.sqlite')
    query, add, info = _clients(ros_client)
    res = ros_client.call(query, GetControlPoint.Request(features=[0.1] * D))
    assert not res.success and res.error_code == GetControlPoint.Response.NO_EXPERIENCES
    assert 'no experiences' in res.message
    data = sweep(objects=2, per_object=400, dimension=D, seed=5)
    particles = 0
    for i in range(len(data)):
        r = ros_client.call(add, _add(str(data.object_id[i]), data.features[i], data.cp[i],
                                      bool(data.success[i]), float(data.min_clearance[i])))
        assert r.accepted, r.message
        particles += int(data.success[i])
        assert r.particles == particles
    sel = data.object_id == 'strip-1'
    res = ros_client.call(query, GetControlPoint.Request(features=data.features[sel][0]))
    assert res.success, res.message
    ok = data.success
    core = CompoundKDE.from_particles(data.object_id[ok], data.features[ok], data.cp[ok],
                                      data.min_clearance[ok], DensityConfig()).query(
        data.features[sel][0])
    assert res.particles == core.particles >= int((sel & ok).sum())
    np.testing.assert_allclose([res.control_point.x, res.control_point.z,
                                res.control_point.pitch], core.cp, atol=1e-9)
    assert res.density == pytest.approx(core.density)
    assert res.expected_clearance == pytest.approx(core.expected_clearance) and \
        res.expected_clearance > 0.0
    for features, code in (([0.1] * (D + 1), GetControlPoint.Response.WRONG_DIMENSION),
                           ([float('nan')] * D, GetControlPoint.Response.INVALID_FEATURES),
                           ([50.0] * D, GetControlPoint.Response.NO_SUPPORT)):
        res = ros_client.call(query, GetControlPoint.Request(features=features))
        assert not res.success and res.error_code == code, res.message
    assert 'expected 4' in ros_client.call(
        query, GetControlPoint.Request(features=[0.1])).message
    for req, code in ((_add('x', [0.1] * 2), AddExperience.Response.WRONG_DIMENSION),
                      (_add('x', [0.1] * D, source='lab'),
                       AddExperience.Response.INVALID_ARGUMENT),
                      (_add('', [0.1] * D), AddExperience.Response.INVALID_ARGUMENT),
                      (_add('x', [0.1] * D, clearance=-1.0),
                       AddExperience.Response.INVALID_ARGUMENT)):
        r = ros_client.call(add, req)
        assert not r.accepted and r.error_code == code, r.message
        assert r.particles == particles
    inf = ros_client.call(info, GetDensityInfo.Request())
    assert (inf.experiences, inf.particles, inf.objects, inf.feature_dimension) == \
        (len(data), particles, 2, D)
    assert inf.weighting == 'clearance' and inf.kernels == particles
    # every get_control_point answered so far, refusals too, timed by the server itself (the
    # resend of a query unanswered after 2 s could add one: at least the ones sent)
    assert inf.queries == len(inf.recent_query_ms) >= 6
    assert all(0.0 < t < 30e3 for t in inf.recent_query_ms), list(inf.recent_query_ms)


def test_a_query_after_an_acknowledged_add_sees_it(spawn, ros_exe, ros_client, tmp_path):
    # 100 objects: the k-d tree support, the multi-group path and its caches are all in use
    store = tmp_path / 'm.sqlite'
    data = many_objects(3000, 100, dimension=D, spacing=0.15, seed=3)
    with ExperienceStore(str(store)) as s:
        s.add_arrays(data)
    _server(spawn, ros_exe, store, 'sigma_o:=0.1')
    query, add, _ = _clients(ros_client)
    rows = {k: list(getattr(data, k)) for k in ('object_id', 'features', 'cp', 'min_clearance')}
    config = DensityConfig(sigma_o=0.1)

    def ask(f):
        return ros_client.call(query, GetControlPoint.Request(features=[float(v) for v in f]))

    def expected(f):
        kde = CompoundKDE.from_particles(rows['object_id'], np.array(rows['features']),
                                         np.array(rows['cp']), np.array(rows['min_clearance']),
                                         config)
        return kde.query(f)
    between = 0.5 * (data.features[0] + data.features[-1])
    near = data.features[0] + 0.01
    far = np.full(D, 3.0)
    for f in (between, near, between + 0.01, near - 0.01):       # warm every cache
        assert ask(f).success
    assert ask(far).error_code == GetControlPoint.Response.NO_SUPPORT
    sent = [('new-far', far, (0.3, 0.7, 0.2), 0.002)] + [
        (str(data.object_id[0]), data.features[0], tuple(cp), 0.0065)
        for cp in np.random.default_rng(5).uniform(0.0, 1.0, (6, 3))]
    for object_id, f, cp, clearance in sent:
        ack = ros_client.call(add, _add(object_id, f, cp=cp, clearance=clearance))
        assert ack.accepted
        for k, v in zip(('object_id', 'features', 'cp', 'min_clearance'),
                        (object_id, np.asarray(f, float), np.asarray(cp, float), clearance)):
            rows[k].append(v)
        for f0 in (far, near, between):   # every answer is the density with the new particle
            got, want = ask(f0), expected(f0)
            assert got.success and got.particles == want.particles
            assert got.density == pytest.approx(want.density, rel=1e-6)
            np.testing.assert_allclose(
                [got.control_point.x, got.control_point.z, got.control_point.pitch], want.cp,
                atol=1e-6)
    assert ask(far).particles == 1


def test_burst_of_200_concurrent_calls_is_answered_in_full(spawn, ros_exe, ros_client, tmp_path):
    _server(spawn, ros_exe, tmp_path / 'b.sqlite')
    query, add, info = _clients(ros_client)
    assert add.wait_for_service(timeout_sec=20) and query.wait_for_service(timeout_sec=20)
    futures = [add.call_async(_add(f'burst-{i}', [0.1 * (i % 3)] * D, clearance=0.001 + i * 1e-5))
               for i in range(200)]
    answers = [ros_client.wait(f, 60) for f in futures]
    assert all(a.accepted for a in answers)
    assert sorted(a.particles for a in answers) == list(range(1, 201))
    futures = [query.call_async(GetControlPoint.Request(features=[0.1] * D)) for _ in range(200)]
    answers = [ros_client.wait(f, 60) for f in futures]
    assert all(a.success for a in answers), [a.message for a in answers if not a.success][:3]
    assert ros_client.call(info, GetDensityInfo.Request()).particles == 200


def test_several_query_processes_while_one_inserts(spawn, ros_exe, ros_client, tmp_path):
    store = tmp_path / 'c.sqlite'
    data = _prefill(store)
    successes = int(data.success.sum())
    _server(spawn, ros_exe, store)
    f0 = ','.join(repr(float(v)) for v in data.features[0])
    queriers = [spawn(CLIENT, 'query', '150', f0) for _ in range(3)]
    inserter = spawn(CLIENT, 'insert', '150', 'conc', str(D))
    for proc in queriers + [inserter]:
        proc.wait_for_output('done', 120)
    for proc in queriers:
        assert 'done query ok=150 of 150' in proc.output()
    assert 'done insert ok=150 of 150' in inserter.output()
    _, _, info = _clients(ros_client)
    inf = ros_client.call(info, GetDensityInfo.Request())
    assert inf.particles == successes + 150 and inf.experiences == len(data) + 150


def test_a_query_sees_every_experience_acknowledged_before_it_was_sent(
        spawn, ros_exe, ros_client, tmp_path):
    # another process keeps querying, so the density is rebuilt and answered in the pool while
    # this client inserts: each insert's particle must be in the next query's answer
    store = tmp_path / 'ryw.sqlite'
    data = _prefill(store)
    server = _server(spawn, ros_exe, store)
    f0 = ','.join(repr(float(v)) for v in data.features[0])
    busy = spawn(CLIENT, 'query', '200', f0)
    busy.wait_for_output('query client ready', 30)
    query, add, _ = _clients(ros_client)
    assert add.wait_for_service(timeout_sec=20) and query.wait_for_service(timeout_sec=20)
    rng = np.random.default_rng(5)
    for i in range(30):
        # 12 sigma_o from any other particle: it alone carries weight there
        features = [2.0 + 0.6 * (i % 5), 2.0 + 0.6 * (i // 5)] + [2.0] * (D - 2)
        cp = 0.5 + 0.3 * rng.uniform(-1.0, 1.0, 3)
        assert ros_client.call(add, _add(f'ryw-{i}', features, cp=cp)).accepted
        got = ros_client.call(query, GetControlPoint.Request(features=features))
        assert got.success and got.particles == 1, got.message
        np.testing.assert_allclose(
            [got.control_point.x, got.control_point.z, got.control_point.pitch], cp, atol=1e-3)
    busy.wait_for_output('done', 120)
    assert 'done query ok=200 of 200' in busy.output()
    # the groups' modes were searched in the background, after ready (answers unchanged)
    server.wait_for_output('warmed: modes of 2 feature group(s) searched in', 30)


def test_a_sparse_server_compresses_after_ready_and_answers_as_the_sparse_density(
        spawn, ros_exe, ros_client, tmp_path):
    store = tmp_path / 'sparse.sqlite'
    data = _prefill(store)
    server = _server(spawn, ros_exe, store, 'sparse:=true', 'sparse_target:=200')
    server.wait_for_output('first compressed to the sparse density of', 60)
    query, add, info = _clients(ros_client)
    inf = ros_client.call(info, GetDensityInfo.Request())
    ok = data.success
    assert inf.particles == int(ok.sum()) and 0 < inf.kernels <= 200, (inf.particles,
                                                                       inf.kernels)
    # the answer is the sparse density's, built in this process from the same particles
    core = compress(CompoundKDE.from_particles(data.object_id[ok], data.features[ok],
                                               data.cp[ok], data.min_clearance[ok],
                                               DensityConfig()), 200)
    assert len(core.kernels) == inf.kernels
    for f0 in (data.features[0], 0.5 * (data.features[0] + data.features[-1])):
        got = ros_client.call(query, GetControlPoint.Request(features=[float(v) for v in f0]))
        want = core.query(f0)
        assert got.success, got.message
        np.testing.assert_allclose([got.control_point.x, got.control_point.z,
                                    got.control_point.pitch], want.cp, atol=1e-9)
        assert got.density == pytest.approx(want.density)
    # an experience acknowledged after the compression is in the next answer (raw, on top)
    far = [3.0] * D
    assert ros_client.call(add, _add('late', far, cp=(0.4, 0.6, 0.5))).accepted
    got = ros_client.call(query, GetControlPoint.Request(features=far))
    assert got.success and got.particles == 1, got.message
    assert ros_client.call(info, GetDensityInfo.Request()).particles == inf.particles + 1


def test_sigkill_mid_stream_loses_no_acknowledged_experience(spawn, ros_exe, ros_client,
                                                             tmp_path):
    store = tmp_path / 'd.sqlite'
    server = _server(spawn, ros_exe, store)
    _, add, info = _clients(ros_client)
    assert add.wait_for_service(timeout_sec=20)
    acked, pending, sent = [], {}, 0
    killed = False
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        while len(pending) < 8 and sent < 2000:      # keep 8 calls in flight
            pending[sent] = add.call_async(_add(f'dur-{sent}', [0.2] * D,
                                                success=sent % 5 != 0))
            sent += 1
        for i, fut in list(pending.items()):
            if fut.done():
                if fut.result().accepted:
                    acked.append(i)
                del pending[i]
        if len(acked) >= 100 and not killed:
            os.killpg(server.popen.pid, signal.SIGKILL)
            server.popen.wait(10)
            killed = True
            break
        time.sleep(0.001)
    assert killed and len(pending) > 0, 'the kill should land with calls in flight'
    with ExperienceStore(str(store)) as s:
        ids = set(s.arrays().object_id.tolist())
        stored_successes = s.count(success=True)
    missing = [i for i in acked if f'dur-{i}' not in ids]
    assert not missing, f'acknowledged but not stored: {missing}'
    _server(spawn, ros_exe, store)
    # the killed server's endpoints linger in discovery until their lease ends, so a request
    # sent before the new server matched is lost: retry, bounded
    inf = None
    for _ in range(15):
        future = info.call_async(GetDensityInfo.Request())
        t_end = time.monotonic() + 2.0
        while not future.done() and time.monotonic() < t_end:
            time.sleep(0.01)
        if future.done():
            inf = future.result()
            break
        info.remove_pending_request(future)
    assert inf is not None, 'the restarted server did not answer within 30 s'
    assert inf.particles == stored_successes
    assert inf.particles >= sum(1 for i in acked if i % 5 != 0)


def test_density_tool_offline_and_over_dds(spawn, ros_exe, tmp_path):
    store = tmp_path / 't.sqlite'
    data = _prefill(store, 600)
    tool = ros_exe('pegflex_learning', 'density_tool')
    f0 = ','.join(repr(float(v)) for v in data.features[0])
    info = spawn(tool, 'info', '--store', store)
    assert info.popen.wait(60) == 0
    assert f'experiences {len(data)}' in info.output()
    # a path that is not there is refused by the commands that read a store (not made empty)
    for cmd in (['info'], ['export', tmp_path / 'none.npz']):
        typo = spawn(tool, cmd[0], '--store', tmp_path / 'typo.sqlite', *cmd[1:])
        assert typo.popen.wait(60) == 1, typo.output()
        assert typo.output().strip().splitlines() == [
            f'density_tool {cmd[0]}: {tmp_path / "typo.sqlite"}: no such store; expected an '
            'existing experience store (density_tool import makes one from a dataset)']
    assert not (tmp_path / 'typo.sqlite').exists() and not (tmp_path / 'none.npz').exists()
    # one object's features as --features takes them (the README's query example)
    name = str(data.object_id[0])
    of = spawn(tool, 'info', '--store', store, '--features-of', name)
    assert of.popen.wait(60) == 0, of.output()
    np.testing.assert_allclose([float(v) for v in of.output().strip().split(',')],
                               data.features[data.object_id == name].mean(axis=0), rtol=1e-8)
    nope = spawn(tool, 'info', '--store', store, '--features-of', 'nope')
    assert nope.popen.wait(60) == 1 and "no object 'nope'" in nope.output(), nope.output()
    out = tmp_path / 'x.npz'
    assert spawn(tool, 'export', '--store', store, out).popen.wait(60) == 0
    imp = spawn(tool, 'import', '--store', tmp_path / 'copy.sqlite', out)
    assert imp.popen.wait(60) == 0 and f'imported {len(data)}' in imp.output()
    png = tmp_path / 'fig.png'
    plot = spawn(tool, 'plot', '--store', store, '--features', f0, '--out', png)
    assert plot.popen.wait(120) == 0, plot.output()
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20000
    _server(spawn, ros_exe, store)
    q = spawn(tool, 'query', '--features', f0)
    assert q.popen.wait(60) == 0, q.output()
    assert 'success: True' in q.output() and 'control_point: x=' in q.output()
    bad = spawn(tool, 'query', '--features', '0.1')
    assert bad.popen.wait(60) == 1 and 'error_code: 2 (WRONG_DIMENSION)' in bad.output()
    # a success needs its clearance (0 would weigh nothing under the clearance weighting)
    bare = spawn(tool, 'add', '--object-id', 'tool-add', '--features', f0, '--cp', '0.5,0.5,0.5',
                 '--success', '1')
    assert bare.popen.wait(60) == 2 and 'a success needs --clearance' in bare.output()
    # an add goes once (its probe, an add without features, is refused): one experience more
    add = spawn(tool, 'add', '--object-id', 'tool-add', '--features', f0, '--cp', '0.5,0.5,0.5',
                '--success', '1', '--clearance', '0.002')
    assert add.popen.wait(60) == 0 and 'accepted: True' in add.output(), add.output()
    status = spawn(tool, 'status')
    assert status.popen.wait(60) == 0, status.output()
    assert f'experiences: {len(data) + 1}' in status.output(), status.output()
    # the two queries above (a resend may add one), timed by the server
    timed = re.search(r'^queries: (\d+)\nquery_ms: p50 [0-9.]+ p99 [0-9.]+ over the last '
                      r'(\d+) queries', status.output(), re.M)
    assert timed and int(timed[1]) == int(timed[2]) >= 2, status.output()


@pytest.mark.parametrize('inherited', ['default', 'ignored'])
def test_density_tool_stops_on_ctrl_c_with_one_line(spawn, ros_exe, ros_client, inherited):
    # no server: the query waits for the service; Ctrl-C (SIGINT) once its node is up ends it
    # with one line and exit 130, not rclpy's RCLError traceback (its handler had shut the
    # context down under wait_for_service); also where SIGINT came in ignored (started in the
    # background by a script), which Python would otherwise keep
    tool = [ros_exe('pegflex_learning', 'density_tool'), 'query', '--features', '0.1,0.2',
            '--timeout', '120']
    q = spawn(*(tool if inherited == 'default' else
                ['bash', '-c', "trap '' INT; exec \"$0\" \"$@\"", *tool]))
    assert wait_until(lambda: any(n.startswith('density_tool_')
                                  for n in ros_client.node.get_node_names()), 60), q.output()
    assert q.stop(signal.SIGINT, timeout=30) == 130, q.output()
    assert q.output().strip().splitlines() == ['density_tool query: interrupted'], q.output()
