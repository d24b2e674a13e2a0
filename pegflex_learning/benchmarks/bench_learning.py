# SPDX-License-Identifier: Apache-2.0
"""
Benchmark: get_control_point round trip beside a bare Trigger round trip; durable inserts/s.

Run from the workspace root after ``source install/setup.bash``::

    python pegflex_learning/benchmarks/bench_learning.py [--million] [--calls 200]

For 1k, 10k, 100k (and with ``--million`` 1M, sparse on) particles it fills a store with a
synthetic sweep (:mod:`pegflex_learning.synthetic`: the particles of an object share its
feature vector, as in a sweep), and once more for 10k with every particle's features jittered
by N(0, ``JITTER``) per component (no two particles share a feature vector, so no query takes
the per-group mode of :meth:`CompoundKDE.query`: the general search path), starts
density_server on it, and from one
client (executor spinning in a background thread, caller waiting on the future) alternates
get_control_point calls (a different f0 each call) with std_srvs/Trigger calls to a plain
single-threaded rclpy node in another process. It also times sequential add_experience calls
(each answered only after its commit). Figures go to docs/benchmarks/learning.md.
"""

import argparse
import datetime
import os
from pathlib import Path
import platform
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

HERE = Path(__file__).resolve().parent
JITTER = 0.002   # feature jitter of the per-particle case (sigma_o is 0.05)


def _cpu() -> str:
    try:
        for line in open('/proc/cpuinfo'):
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip() + f' ({os.cpu_count()} CPUs)'
    except OSError:
        pass
    return platform.processor()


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


def main() -> int:
    """Run the benchmark and write docs/benchmarks/learning.md."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--million', action='store_true', help='also 1M particles (sparse on)')
    ap.add_argument('--calls', type=int, default=200)
    ap.add_argument('--out', default=str(HERE.parents[1] / 'docs' / 'benchmarks' / 'learning.md'))
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', '91')
    from ament_index_python.packages import get_package_prefix
    from pegflex_common.qos import SERVICE_QOS
    from pegflex_learning.store import ExperienceStore
    from pegflex_learning.synthetic import successes
    from pegflex_msgs.msg import ControlPoint
    from pegflex_msgs.srv import AddExperience, GetControlPoint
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
    rows, insert_rate = [], None
    load = os.getloadavg()
    cases = [(1000, False, False), (10000, False, False), (10000, False, True),
             (100000, False, False)] + ([(1000000, True, False)] if args.million else [])
    try:
        trig = node.create_client(Trigger, '/pegflex_bench/trigger')
        assert trig.wait_for_service(timeout_sec=30)
        _settle(trig, Trigger.Request())
        rng = np.random.default_rng(7)
        for n, sparse, jitter in cases:
            data = successes(n, objects=3, dimension=10, seed=n)
            if jitter:
                data.features[:] += np.random.default_rng(n + 1).normal(
                    0.0, JITTER, data.features.shape)
            store = tmp / f'store_{n}{"_jitter" if jitter else ""}.sqlite'
            with ExperienceStore(str(store)) as s:
                s.add_arrays(data)
            t0 = time.perf_counter()
            server = _start([server_exe, '--ros-args', '-p', f'store_path:={store}', '-p',
                             f'sparse:={str(sparse).lower()}', '-p', 'sparse_target:=2000'],
                            'density_server ready', tmp / f'server_{store.stem}.log')
            startup = time.perf_counter() - t0
            try:
                query = node.create_client(GetControlPoint, '/pegflex/get_control_point',
                                           qos_profile=SERVICE_QOS)
                assert query.wait_for_service(timeout_sec=30)
                feats = data.features[rng.integers(0, n, args.calls + 10)]
                feats = feats + rng.normal(0.0, 0.003, feats.shape)

                def q_req(i, feats=feats):
                    return GetControlPoint.Request(features=feats[i].tolist())
                _settle(query, q_req(0))
                _rtt(query, q_req, 10)                           # warm-up
                _rtt(trig, lambda i: Trigger.Request(), 10)
                tq, tt = [], []
                for i in range(args.calls):                      # interleaved, same client
                    tq.append(_rtt(query, lambda _i, i=i: q_req(i + 10), 1)[0])
                    tt.append(_rtt(trig, lambda _i: Trigger.Request(), 1)[0])
                tq, tt = np.array(tq), np.array(tt)
                rows.append((n, sparse, jitter, np.percentile(tq, 50), np.percentile(tq, 99),
                             np.percentile(tt, 50), np.percentile(tt, 99), startup))
                print(f'{n} particles sparse={sparse} jitter={jitter}: get_control_point p50 '
                      f'{rows[-1][3]:.2f} ms p99 {rows[-1][4]:.2f} ms; Trigger p50 '
                      f'{rows[-1][5]:.2f} ms p99 {rows[-1][6]:.2f} ms', flush=True)
                if n == 1000:
                    add = node.create_client(AddExperience, '/pegflex/add_experience',
                                             qos_profile=SERVICE_QOS)
                    assert add.wait_for_service(timeout_sec=30)

                    def a_req(i, d=data.features.shape[1]):
                        return AddExperience.Request(
                            object_id=f'bench-{i}', features=[0.1] * d, success=True,
                            control_point=ControlPoint(x=0.5, z=0.5, pitch=0.5),
                            min_clearance=0.001, source='sim')
                    _settle(add, a_req(-1))
                    ta = _rtt(add, a_req, 500)
                    insert_rate = 1e3 / ta.mean()
                    print(f'add_experience: {insert_rate:.0f} durable inserts/s sequential '
                          f'(p50 {np.percentile(ta, 50):.2f} ms)', flush=True)
                    node.destroy_client(add)
                node.destroy_client(query)
            finally:
                _stop(server)
    finally:
        executor.shutdown()
        spin.join(10)
        node.destroy_node()
        rclpy.try_shutdown()
        _stop(trigger)
    lines = [
        '# pegflex_learning benchmark', '',
        f'Generated by `python pegflex_learning/benchmarks/bench_learning.py'
        f'{" --million" if args.million else ""}` on '
        f'{datetime.datetime.now().isoformat(timespec="seconds")}.', '',
        f'- machine: `{" ".join(platform.uname())}`', f'- CPU: {_cpu()}',
        f'- load average (1, 5, 15 min) at the start: {load[0]:.1f}, {load[1]:.1f}, '
        f'{load[2]:.1f} (other processes share the machine: figures vary between runs)',
        f'- {args.calls} calls per case, interleaved from one client (executor spinning in a '
        'background thread, caller waiting on the future); each get_control_point uses a '
        'different f0; synthetic sweep of 3 objects, d = 10, sigma_p = sigma_o = 0.05, '
        'clearance weights; Trigger served by a plain single-threaded rclpy node.', '',
        '| particles | features | sparse | get_control_point p50 [ms] | p99 [ms] | '
        'Trigger p50 [ms] | p99 [ms] | p50 ratio | server start [s] |',
        '|---|---|---|---|---|---|---|---|---|']
    for n, sparse, jitter, qp50, qp99, tp50, tp99, start in rows:
        lines.append(f'| {n} | {f"per particle (jitter {JITTER})" if jitter else "per object"} | '
                     f'{"on (2000 kernels)" if sparse else "off"} | {qp50:.2f} | '
                     f'{qp99:.2f} | {tp50:.2f} | {tp99:.2f} | {qp50 / tp50:.1f}x | {start:.1f} |')
    if insert_rate is not None:
        lines += ['', f'add_experience, sequential calls, each answered after its SQLite commit '
                  f'(WAL, synchronous=FULL): {insert_rate:.0f} durable inserts/s (1k store).']
    lines += ['', 'Features "per object": every particle of an object carries its feature vector '
              '(as in a sweep), so a query whose support is one object is answered from that '
              "object's cp mixture, searched once per density (CompoundKDE.group_mode: exact, "
              'the argmax of a single-group conditional does not depend on f0). "per particle": '
              'no two particles share features, every query runs the full mode search. '
              'density_server answers queries in its executor thread (CellExecutor, queries '
              'inline), '
              'inserts in a pool.', '',
              'Goals (issue #4): 10k p50 <= 2x Trigger; 1M (sparse) p50 <= 20x Trigger.', '']
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text('\n'.join(lines))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
