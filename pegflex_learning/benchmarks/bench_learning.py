# SPDX-License-Identifier: Apache-2.0
"""
Benchmark: get_control_point round trip beside a bare Trigger round trip; durable inserts/s.

Run from the workspace root after ``source install/setup.bash``::

    python pegflex_learning/benchmarks/bench_learning.py [--million] [--calls 200]
        [--sizes 10000,100000] [--cases sweep,lattice20,lattice200,jitter] [--sparse 2000]

For 10k and 100k (and with ``--million`` 1M) particles, four stores each (issue #16): ``sweep``,
3 objects as a sweep makes them (:func:`~pegflex_learning.synthetic.successes`, d = 10, the
particles of an object share its features, sigma_o 0.05); ``lattice20`` and ``lattice200``, 20
and 200 objects whose features sit on a lattice spaced 0.15, closer than 2 sigma_o = 0.2
(:func:`~pegflex_learning.synthetic.many_objects`, d = 3, sigma_o 0.1); ``jitter``, the sweep
with every particle's features jittered by N(0, ``JITTER``) per component (no two particles
share features). Each store is served by density_server (raw particles, sparse off; with
``--sparse TARGET`` its sparse density of about TARGET kernels, into learning_sparse.md); from one
client (executor spinning in a background thread, caller waiting on the future) it alternates
get_control_point calls with std_srvs/Trigger calls to a plain single-threaded rclpy node in
another process, for queries "at" an object (a particle's features + N(0, 0.003)) and "between"
two objects (the midpoint of two objects' features), a different f0 every call. It also times
sequential add_experience calls (each answered only after its commit), alone and while a second
thread keeps querying. Figures go to docs/benchmarks/learning.md.
"""

import argparse
import datetime
import os
from pathlib import Path
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
from pegflex_common.machine import cpu_model

HERE = Path(__file__).resolve().parent
JITTER = 0.002   # feature jitter of the per-particle case (sigma_o is 0.05)


def _start(argv, ready, log):
    out = open(log, 'wb')
    proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        if ready in Path(log).read_text(errors='replace'):
            return proc
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise RuntimeError(f'{argv} did not become ready:\n{Path(log).read_text()}')


def _wait_for(log, text, proc, timeout=600):
    """Wait until the server's log shows ``text`` (its background warm-up, before timing)."""
    deadline = time.monotonic() + timeout
    while text not in Path(log).read_text(errors='replace'):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f'{log}: no {text!r}:\n{Path(log).read_text()}')
        time.sleep(0.05)


def _stop(proc):
    import signal
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)


def _settle(client, request, attempts=15):
    """
    Call until one answer arrives (not timed).

    The server's response writer may match the new client's reader after the client saw the
    service (discovery is not symmetric): the server then drops its response ("failed to send
    response"), so the first call is retried, bounded.
    """
    for _ in range(attempts):
        done = threading.Event()
        fut = client.call_async(request)
        fut.add_done_callback(lambda _f: done.set())
        if done.wait(2.0):
            return
        client.remove_pending_request(fut)
    raise RuntimeError(f'{client.srv_name}: no answer in {attempts} attempts of 2 s')


def _rtt(client, request, n):
    times = []
    for i in range(n):
        done = threading.Event()
        req = request(i)
        t0 = time.perf_counter()
        fut = client.call_async(req)
        fut.add_done_callback(lambda _f: done.set())
        if not done.wait(60):
            raise RuntimeError(f'{client.srv_name}: no answer within 60 s')
        times.append(time.perf_counter() - t0)
        res = fut.result()
        if not getattr(res, 'success', getattr(res, 'accepted', True)):
            raise RuntimeError(f'{client.srv_name}: {res.message}')
    return np.array(times) * 1e3


CASES = {
    # name: (objects, dimension, lattice spacing, jitter, sigma_o, description)
    'sweep': (3, 10, 0.0, 0.0, 0.05, '3 objects as a sweep makes them (d = 10)'),
    'lattice20': (20, 3, 0.15, 0.0, 0.1, '20 objects, features on a lattice spaced 0.15 (d = 3)'),
    'lattice200': (200, 3, 0.15, 0.0, 0.1,
                   '200 objects, features on a lattice spaced 0.15 (d = 3)'),
    'jitter': (3, 10, 0.0, JITTER, 0.05, f'sweep, per-particle features (jitter {JITTER})'),
}


def _data(n, case):
    from pegflex_learning.synthetic import many_objects, successes
    objects, d, spacing, jitter, _, _ = CASES[case]
    if spacing > 0.0:
        return many_objects(n, objects, dimension=d, spacing=spacing, seed=n)
    data = successes(n, objects=objects, dimension=d, seed=n)
    if jitter:
        data.features[:] += np.random.default_rng(n + 1).normal(0.0, jitter, data.features.shape)
    return data


def _features(data, kind, count, rng):
    """Return (count, d) query features "at" an object or "between" two objects."""
    if kind == 'at':
        f = data.features[rng.integers(0, len(data), count)]
        return f + rng.normal(0.0, 0.003, f.shape)
    names, first = np.unique(data.object_id, return_index=True)
    mean = np.array([data.features[data.object_id == o].mean(0) for o in names])
    pairs = np.array([rng.choice(len(names), 2, replace=False) for _ in range(count)])
    return 0.5 * (mean[pairs[:, 0]] + mean[pairs[:, 1]])


def main() -> int:
    """Run the benchmark and write docs/benchmarks/learning.md."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--million', action='store_true', help='also 1M particles')
    ap.add_argument('--sizes', default='10000,100000')
    ap.add_argument('--cases', default=','.join(CASES))
    ap.add_argument('--calls', type=int, default=200)
    ap.add_argument('--inserts-only', action='store_true', help='only the durable inserts, '
                    'on the lattice200 store of every size, into docs/benchmarks/inserts.md')
    ap.add_argument('--sparse', type=int, default=0, metavar='TARGET',
                    help='serve the sparse density of about TARGET kernels (density_server '
                    'sparse:=true sparse_target:=TARGET; issue #16 states its 1M goal so), '
                    'into docs/benchmarks/learning_sparse.md')
    ap.add_argument('--out', default=None, help='the page (default docs/benchmarks/'
                    'learning.md; inserts.md with --inserts-only, learning_sparse.md with '
                    '--sparse)')
    args = ap.parse_args()
    args.out = args.out or str(HERE.parents[1] / 'docs' / 'benchmarks' / (
        'inserts.md' if args.inserts_only else
        'learning_sparse.md' if args.sparse else 'learning.md'))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', '91')
    from ament_index_python.packages import get_package_prefix
    from pegflex_common.qos import SERVICE_QOS
    from pegflex_learning.store import ExperienceStore
    from pegflex_msgs.msg import ControlPoint
    from pegflex_msgs.srv import AddExperience, GetControlPoint, GetDensityInfo
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from std_srvs.srv import Trigger

    server_exe = str(Path(get_package_prefix('pegflex_learning')) / 'lib' / 'pegflex_learning'
                     / 'density_server')
    tmp = Path(tempfile.mkdtemp(prefix='pegflex_bench_'))
    trigger = _start([sys.executable, str(HERE / 'trigger_server.py')], 'trigger server ready',
                     tmp / 'trigger.log')
    rclpy.init()
    node = rclpy.create_node('pegflex_bench_client')
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    rows, inserts = [], []
    load = os.getloadavg()
    sizes = [int(v) for v in args.sizes.split(',') if v] + ([1000000] if args.million else [])
    cases = ['lattice200'] if args.inserts_only else args.cases.split(',')
    print(f'load average at the start (1, 5, 15 min): {load[0]:.1f} {load[1]:.1f} '
          f'{load[2]:.1f} (the machine is shared: figures vary between runs)', flush=True)
    try:
        trig = node.create_client(Trigger, '/pegflex_bench/trigger')
        assert trig.wait_for_service(timeout_sec=30)
        _settle(trig, Trigger.Request())
        rng = np.random.default_rng(7)
        for n in sizes:
            for case in cases:
                data = _data(n, case)
                store = tmp / f'store_{n}_{case}.sqlite'
                with ExperienceStore(str(store)) as st:
                    st.add_arrays(data)
                t0 = time.perf_counter()
                server = _start([server_exe, '--ros-args', '-p', f'store_path:={store}',
                                 '-p', f'sigma_o:={CASES[case][4]}']
                                + (['-p', 'sparse:=true', '-p', f'sparse_target:={args.sparse}']
                                   if args.sparse else []),
                                'density_server ready', tmp / f'server_{store.stem}.log')
                startup = time.perf_counter() - t0
                _wait_for(tmp / f'server_{store.stem}.log', 'warmed:', server)   # not timed
                warmed = time.perf_counter() - t0
                print(f'{n} {case}: server ready in {startup:.1f} s, its groups warmed '
                      f'{warmed:.1f} s after the start', flush=True)
                try:
                    query = node.create_client(GetControlPoint, '/pegflex/get_control_point',
                                               qos_profile=SERVICE_QOS)
                    assert query.wait_for_service(timeout_sec=30)
                    info = node.create_client(GetDensityInfo, '/pegflex/get_density_info',
                                              qos_profile=SERVICE_QOS)
                    for kind in () if args.inserts_only else ('at', 'between'):
                        feats = _features(data, kind, args.calls + 10, rng)

                        def q_req(i, feats=feats):
                            return GetControlPoint.Request(features=feats[i].tolist())
                        _settle(query, q_req(0))
                        _rtt(query, q_req, 10)                           # warm-up
                        _rtt(trig, lambda i: Trigger.Request(), 10)
                        tq, tt = [], []
                        for i in range(args.calls):                      # interleaved
                            tq.append(_rtt(query, lambda _i, i=i: q_req(i + 10), 1)[0])
                            tt.append(_rtt(trig, lambda _i: Trigger.Request(), 1)[0])
                        tq, tt = np.array(tq), np.array(tt)
                        # the server's own time of the same calls: its last args.calls queries
                        own = np.array(_server_times(info, GetDensityInfo)[-args.calls:])
                        rows.append((n, case, kind, np.percentile(tq, 50), np.percentile(tq, 99),
                                     np.percentile(own, 50), np.percentile(tt, 50),
                                     np.percentile(tt, 99), startup, warmed))
                        r = rows[-1]
                        print(f'{n} {case} {kind}: get_control_point p50 {r[3]:.2f} ms p99 '
                              f'{r[4]:.2f} ms (the server itself p50 {r[5]:.2f} ms); Trigger '
                              f'p50 {r[6]:.2f} ms p99 {r[7]:.2f} ms; {r[3] / r[6]:.1f}x; server '
                              f'start {startup:.1f} s', flush=True)
                    if case == 'lattice200' and (args.inserts_only or n == sizes[0]):
                        inserts.append(_inserts(node, query, data, rng, AddExperience,
                                                ControlPoint, GetControlPoint, SERVICE_QOS, n))
                    node.destroy_client(query)
                    node.destroy_client(info)
                finally:
                    _stop(server)
    finally:
        executor.shutdown()
        spin.join(10)
        node.destroy_node()
        rclpy.try_shutdown()
        _stop(trigger)
        shutil.rmtree(tmp, ignore_errors=True)        # the stores (about 150 MB per 1M)
    _write(args, rows, inserts, load, cases)
    return 0


def _server_times(info, GetDensityInfo):
    """Return the server's own times [ms] of its last queries (get_density_info)."""
    assert info.wait_for_service(timeout_sec=30)
    done = threading.Event()
    fut = info.call_async(GetDensityInfo.Request())
    fut.add_done_callback(lambda _f: done.set())
    if not done.wait(60):
        raise RuntimeError('get_density_info: no answer within 60 s')
    return list(fut.result().recent_query_ms)


def _inserts(node, query, data, rng, AddExperience, ControlPoint, GetControlPoint, qos, n):
    """
    Time add_experience calls, alone and beside queries.

    300 sequential calls alone, 100 each followed by a query, 300 while a thread queries, 400
    with 8 in flight.
    """
    add = node.create_client(AddExperience, '/pegflex/add_experience', qos_profile=qos)
    assert add.wait_for_service(timeout_sec=30)
    d = data.features.shape[1]
    obj = str(data.object_id[0])
    f_obj = data.features[0].tolist()

    def a_req(i):       # a new particle of an existing object (its group changes every time)
        cp = 0.5 + 0.1 * rng.uniform(-1.0, 1.0, 3)
        return AddExperience.Request(object_id=obj, features=f_obj, success=True,
                                     control_point=ControlPoint(x=cp[0], z=cp[1], pitch=cp[2]),
                                     min_clearance=0.001, source='sim')
    _settle(add, a_req(-1))
    alone = _rtt(add, a_req, 300)
    feats = _features(data, 'between', 4000, rng)

    def q_req(i):
        return GetControlPoint.Request(features=feats[i % len(feats)].tolist())
    # online learning one object at a time: each query right after an acknowledged insert
    # (its density rebuilt first), beside the same queries with no insert between
    after = []
    for i in range(100):
        _rtt(add, lambda _i, i=i: a_req(1000 + i), 1)
        after.append(_rtt(query, lambda _i, i=i: q_req(i), 1)[0])
    steady = _rtt(query, q_req, 100)
    stop = threading.Event()
    answered = []

    def querying():
        i = 0
        while not stop.is_set():
            t = _rtt(query, lambda _i, i=i: GetControlPoint.Request(
                features=feats[i % len(feats)].tolist()), 1)
            answered.append(t[0])
            i += 1
    th = threading.Thread(target=querying)
    th.start()
    time.sleep(0.5)
    t0 = time.perf_counter()
    busy = _rtt(add, a_req, 300)
    wall = time.perf_counter() - t0
    before = len(answered)
    t0 = time.perf_counter()
    pending, sent, done = [], 0, 0
    while done < 400:                 # 8 calls in flight (several inserters), still querying
        while len(pending) < 8 and sent < 400:
            pending.append(add.call_async(a_req(sent)))
            sent += 1
        for fut in [f for f in pending if f.done()]:
            if not fut.result().accepted:
                raise RuntimeError(f'add_experience: {fut.result().message}')
            pending.remove(fut)
            done += 1
        if time.perf_counter() - t0 > 300:
            raise RuntimeError('add_experience: 400 calls not answered within 300 s')
        time.sleep(0.0005)
    wall8 = time.perf_counter() - t0
    stop.set()
    th.join(60)
    node.destroy_client(add)
    res = (n, 1e3 / alone.mean(), np.percentile(alone, 50), 300 / wall,
           np.percentile(busy, 50), before, np.percentile(answered[:before], 50), d,
           400 / wall8, len(answered) - before, np.percentile(after, 50),
           np.percentile(steady, 50))
    print(f'add_experience ({n} particles, lattice200): {res[1]:.0f} durable inserts/s alone '
          f'(p50 {res[2]:.2f} ms); {res[3]:.0f}/s while a thread queried (p50 {res[4]:.2f} ms, '
          f'{res[5]} queries answered meanwhile, p50 {res[6]:.2f} ms); {res[8]:.0f}/s with 8 '
          f'calls in flight while querying ({res[9]} queries meanwhile); a query right after '
          f'each insert p50 {res[10]:.2f} ms ({res[11]:.2f} ms with none between)', flush=True)
    return res


def _write(args, rows, inserts, load, cases):
    every_case = args.inserts_only or args.cases == ','.join(CASES)
    flags = (f'{" --inserts-only" if args.inserts_only else ""}'
             f'{" --million" if args.million else ""}'
             f'{"" if args.sizes == "10000,100000" else " --sizes " + shlex.quote(args.sizes)}'
             f'{"" if every_case else " --cases " + shlex.quote(args.cases)}'
             f'{" --sparse " + str(args.sparse) if args.sparse else ""}')
    lines = [
        '# pegflex_learning benchmark' + (': durable inserts while querying'
                                          if args.inserts_only else ''), '',
        f'Generated by `python pegflex_learning/benchmarks/bench_learning.py{flags}` on '
        f'{datetime.datetime.now().isoformat(timespec="seconds")} at commit '
        f'{_commit()}.', '',
        f'- machine: `{" ".join(platform.uname())}`',
        f'- CPU: {cpu_model()} ({os.cpu_count()} CPUs)',
        f'- load average (1, 5, 15 min) at the start: {load[0]:.1f}, {load[1]:.1f}, '
        f'{load[2]:.1f} (the machine is shared: figures vary between runs)']
    if not args.inserts_only:
        lines += [
            f'- {args.calls} calls per row, interleaved from one client (executor spinning in a '
            'background thread, caller waiting on the future); each get_control_point uses a '
            'different f0; '
            + (f'the sparse density (sparse on, about {args.sparse} kernels merged from the '
               'particles: the modes are those of the compressed density, not of the raw one)'
               if args.sparse else 'raw particles (sparse off)')
            + ', sigma_p = 0.05, clearance weights; '
            'Trigger served by a plain single-threaded rclpy node.', '',
            'Stores: ' + '; '.join(f'`{c}`: {CASES[c][5]}, sigma_o {CASES[c][4]}' for c in cases)
            + '. Queries "at": the features of a particle + N(0, 0.003); "between": the '
            'midpoint of the features of two objects.', '',
            '| particles | store | queries | get_control_point p50 [ms] | p99 [ms] | '
            'the server itself p50 [ms] | Trigger p50 [ms] | p99 [ms] | p50 ratio | '
            'p99 ratio | server ready [s] | warmed [s] |',
            '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for n, case, kind, qp50, qp99, own, tp50, tp99, start, warmed in rows:
        lines.append(f'| {n} | {case} | {kind} | {qp50:.2f} | {qp99:.2f} | {own:.2f} | '
                     f'{tp50:.2f} | {tp99:.2f} | {qp50 / tp50:.1f}x | {qp99 / tp50:.1f}x | '
                     f'{start:.1f} | {warmed:.1f} |')
    for n, rate, p50, busy_rate, busy_p50, answered, q50, d, rate8, answered8, after, \
            steady in inserts:
        lines += ['', f'add_experience ({n}-particle lattice200 store, each call a new particle '
                  'of one existing object, answered after its SQLite commit, WAL, '
                  f'synchronous=FULL): {rate:.0f} durable inserts/s sequential alone (p50 '
                  f'{p50:.2f} ms); {busy_rate:.0f}/s sequential while another thread of the '
                  f'client kept querying between objects ({answered} queries answered '
                  f'meanwhile, p50 {q50:.2f} ms); {rate8:.0f}/s with 8 calls in flight while '
                  f'querying ({answered8} queries meanwhile; concurrent inserts share one '
                  'commit, LiveDensity.record). Online learning one object at a time (a query '
                  'between objects right after each of 100 acknowledged inserts, so that its '
                  f'density is rebuilt first): get_control_point p50 {after:.2f} ms, against '
                  f'{steady:.2f} ms for 100 such queries with no insert between.']
    if not args.inserts_only:
        lines += ['', "The server itself: its own time for the same calls (the density's "
                  "snapshot and query, from get_density_info's recent_query_ms), the rest of "
                  'a round trip being the transport and the two executors (each query here '
                  'follows an idle gap of about one Trigger round trip; bench_query.py times '
                  'queries back to back in one process).',
                  '', 'p99 ratio: get_control_point p99 over Trigger p50 (a round trip). '
                  'Paths (CompoundKDE.query): a query whose support is one feature group is '
                  'answered from the mode of that group, searched once per density; several '
                  'groups of raw particles take the multi-group path (start grid combined from '
                  'cached per-group grids, or, with per-particle features, binned by one sparse '
                  'product whose binning is built once per density; Newton polish over every '
                  'active kernel, one start at a time, its moments from float32 exponentials '
                  "summed in float32 about the box's centre, the answer evaluated in float64; "
                  'kernels kept in group '
                  'order once per density); groups carrying weight are found through a k-d '
                  'tree over the group features above 64 groups; per-particle features of few '
                  'objects (the jitter store) take the path by object (clusters.py: the '
                  'objects near f0 alone get feature factors and are binned into the start '
                  'grid, per-object sparse binnings built once per density; the same polish).',
                  '', 'Server ready: from its start until it logs "density_server ready" and '
                  'answers (the store read and the density built); warmed: until its '
                  'background search of the modes, binnings and k-d tree of the groups is done '
                  '(queries are timed only after it; one that arrives before is answered as '
                  'exactly, the first of a group searching it).']
    lines += ['', 'Goals (issue #16): p50 <= 2x Trigger for every 10k and 100k row, <= 5x at '
              '1M; p99 <= 10x Trigger at 10k; server start < 5 s at 1M; >= 100 durable '
              'inserts/s while queries run.', '']
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text('\n'.join(lines))
    print(f'wrote {args.out}')


def _commit():
    try:
        return subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=HERE, check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


if __name__ == '__main__':
    sys.exit(main())
