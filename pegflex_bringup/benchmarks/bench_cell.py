# SPDX-License-Identifier: Apache-2.0
"""
Cell latency: from a scan being handled to its trajectory being planned, per stage.

Runs the one-process ``cell`` on the paper's three strips in a loop (``--objects`` scans in
all, one every ``--period`` seconds, longer than a cycle so that each scan finds the arm idle;
the shipped density) and reads the coordinator's per-object latency line: model and features
(until the topic path's DeformationModel and ObjectFeatures of the scan are there), control_point,
plan and scan_to_plan (from the scan's arrival at the coordinator to the planned trajectory; the
arm's motion excluded). Prints p50/p90 per stage and writes
docs/benchmarks/cell.md with the date and machine.

Then, unless ``--burst 0``, a burst: a deformation_node and a feature_node in processes of their
own (the cell's parameters), and a node of this script publishing ``--burst`` scans of the
strips at ``--burst-rate`` Hz (reliable, keep-last as deep as the burst, so this side drops
nothing) once both nodes are matched, recording when each model and features message
arrives. Its table (scans sent, models and features received, first publish to last
features, time per scan) is a section of the same page.

    source install/setup.bash && python pegflex_bringup/benchmarks/bench_cell.py [--objects 30]
        [--burst 50 --burst-rate 100] [--dense 20 --dense-faces 50000] [--dense-only]

Then, unless ``--dense 0``, a dense scan (issue #12 item 6): strip_60 at ~50k faces, packed,
published one at a time to a deformation_node and a feature_node of their own, publish ->
/pegflex/features received, against the round trip of a uint8[] message of the same
serialised size through an echo process, interleaved in the same run (goal: p50 at most 3x).
``--dense-only`` runs that case alone and writes docs/benchmarks/cell_dense.md.
"""

import argparse
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Callable, Dict, List

import numpy as np

LINE = re.compile(r'\[coordinator\]: (\S+): (success|FAILED).*\| (.*)$')
STAGES = ['model', 'features', 'control_point', 'plan', 'scan_to_plan', 'insert']


def cpu() -> str:
    try:
        with open('/proc/cpuinfo') as f:
            names = [line.split(':', 1)[1].strip() for line in f if line.startswith('model name')]
        return f'{names[0]} x {len(names)}' if names else platform.processor()
    except OSError:
        return platform.processor()


def matched(node, publisher, *node_names: str) -> bool:
    """Whether the named nodes subscribe to ``publisher``'s topic and it matched every reader."""
    infos = node.get_subscriptions_info_by_topic(publisher.topic_name)
    found = {info.node_name for info in infos}
    return set(node_names) <= found and publisher.get_subscription_count() >= len(infos)


def published_by(subscription, node, node_name: str) -> bool:
    """Whether ``node_name`` publishes ``subscription``'s topic and the reader matched it."""
    infos = node.get_publishers_info_by_topic(subscription.topic_name)
    return (node_name in {info.node_name for info in infos}
            and subscription.get_publisher_count() >= len(infos))


def burst_scans(count: int) -> List:
    """Return ``count`` ScannedObject messages cycling the paper's strips, ids distinct."""
    from pegflex_model.catalogue import CATALOGUE
    from pegflex_model.conversions import material_to_msg, mesh_to_msg
    from pegflex_msgs.msg import ScannedObject
    names = ['strip_40', 'strip_60', 'strip_80']
    tag = f'burst{os.getpid()}'
    scans = []
    for i in range(count):
        obj = CATALOGUE[names[i % len(names)]]
        scans.append(ScannedObject(object_id=f'{tag}-{i:03d}-{obj.name}',
                                   mesh=mesh_to_msg(obj.mesh.vertices, obj.mesh.faces),
                                   material=material_to_msg(obj.material),
                                   grasp_depth=obj.grasp_depth))
    return scans


def _tear_down(executor, spinner, node, context, procs) -> None:
    """Stop the measuring node, then the cell's processes (SIGINT, SIGKILL after 15 s)."""
    import rclpy
    executor.shutdown()
    spinner.join(10)
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def run_burst(count: int, rate: float, exe: Callable[[str, str], str],
              params: str) -> Dict:
    """
    Publish ``count`` scans at ``rate`` Hz to a fresh deformation_node and feature_node.

    Returns the publish times and the arrival times of the models and features by object id
    (time.monotonic, [s]) and ``matched``, whether both nodes were matched before publishing.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from pegflex_msgs.msg import DeformationModel, ObjectFeatures, ScannedObject
    scans = burst_scans(count)
    log = tempfile.NamedTemporaryFile('w+', suffix='.log', delete=False)
    procs = [subprocess.Popen([exe('pegflex_model', name), '--ros-args', '--params-file', params],
                              stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
             for name in ('deformation_node', 'feature_node')]
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(count, 10),
                     reliability=ReliabilityPolicy.RELIABLE)
    result = {'sent': {}, 'models': {}, 'features': {}, 'matched': False, 'log': log.name}
    lock = threading.Lock()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_cell_burst', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)

    def keep(kind: str) -> Callable:
        def on(msg) -> None:
            now = time.monotonic()
            with lock:
                result[kind].setdefault(msg.object_id, now)
        return on
    try:
        models = node.create_subscription(DeformationModel, '/pegflex/deformation',
                                          keep('models'), qos)
        features = node.create_subscription(ObjectFeatures, '/pegflex/features',
                                            keep('features'), qos)
        publisher = node.create_publisher(ScannedObject, '/pegflex/scan', qos)
        spinner.start()
        deadline = time.monotonic() + 60.0

        def ready() -> bool:  # this node matched both, and feature_node reads the models
            readers = node.get_subscriptions_info_by_topic('/pegflex/deformation')
            return (matched(node, publisher, 'deformation_node')
                    and published_by(models, node, 'deformation_node')
                    and published_by(features, node, 'feature_node')
                    and 'feature_node' in {info.node_name for info in readers})
        while time.monotonic() < deadline and all(p.poll() is None for p in procs):
            if ready():
                result['matched'] = True
                break
            time.sleep(0.05)
        if not result['matched']:
            return result
        started = time.monotonic()
        for i, scan in enumerate(scans):  # each on its own deadline, so the rate does not drift
            result['sent'][scan.object_id] = time.monotonic()
            publisher.publish(scan)
            time.sleep(max(0.0, started + (i + 1) / rate - time.monotonic()))
        ids = set(result['sent'])
        deadline = time.monotonic() + 30.0 + count * 1.0
        while time.monotonic() < deadline and all(p.poll() is None for p in procs):
            with lock:
                if ids <= set(result['features']) and ids <= set(result['models']):
                    break
            time.sleep(0.01)
        return result
    finally:
        _tear_down(executor, spinner, node, context, procs)


def burst_section(count: int, rate: float, result: Dict) -> List[str]:
    """Return the page's Burst section (markdown lines) from ``run_burst``'s result."""
    from pegflex_model.deformation_node import BURST_QOS
    head = ['## Burst', '',
            f'{count} scans of the three strips published at {rate:g} Hz by a node of this '
            'script to a deformation_node and a feature_node in processes of their own (the '
            "cell's parameters), once both were matched; this script's publisher and "
            f"subscriptions reliable, keep-last {max(count, 10)}, the nodes' reliable, depth "
            f'{BURST_QOS.depth}. Time per scan: first publish to last features, over the '
            "scans; publish to model and to features: per scan, the first (the nodes' first "
            'message) apart.', '']
    if not result['matched']:
        return head + ['The nodes were not matched within 60 s; nothing was published '
                       f"(see {result['log']}).", '']
    sent = result['sent']
    models = {k: v for k, v in result['models'].items() if k in sent}
    features = {k: v for k, v in result['features'].items() if k in sent}
    first = min(sent.values())
    rows = [('scans sent', f'{len(sent)}'),
            ('publishing took [s]', f'{max(sent.values()) - first:.3f}'),
            ('models received', f'{len(models)} of {len(sent)}'),
            ('features received', f'{len(features)} of {len(sent)}')]
    if features:
        total = max(features.values()) - first
        rows += [('first publish to last features [s]', f'{total:.3f}'),
                 ('time per scan [ms]', f'{total / len(features) * 1e3:.1f}'),
                 ('throughput [scans/s]', f'{len(features) / total:.1f}')]
        if len(features) > 1:
            spread = max(features.values()) - min(features.values())
            rows.append(('first to last features, per scan after the first [ms]',
                         f'{spread / (len(features) - 1) * 1e3:.1f}'))
    for kind, arrived in (('model', models), ('features', features)):
        if arrived:
            latency = np.array([arrived[k] - sent[k] for k in arrived]) * 1e3
            earliest = min(sent, key=sent.get)
            rows.append((f'publish to {kind}: first scan, p50 / p90 / max [ms]',
                         (f'{(arrived[earliest] - sent[earliest]) * 1e3:.1f}, '
                          if earliest in arrived else '-, ')
                         + f'{np.percentile(latency, 50):.1f} / '
                         f'{np.percentile(latency, 90):.1f} / {latency.max():.1f}'))
    table = ['| burst | value |', '|---|---:|'] + [f'| {name} | {value} |' for name, value in rows]
    missing = len(sent) - min(len(models), len(features))
    verdict = (f'All {len(sent)} scans were modelled and featured.' if not missing else
               f'NOT all scans came through: {len(sent) - len(models)} models and '
               f'{len(sent) - len(features)} features missing (see {result["log"]}).')
    return head + table + ['', verdict, '']


def dense_scan(faces: int):
    """Return (ScannedObject of strip_60 scanned at ~``faces`` faces, packed; its face count)."""
    from pegflex_model.catalogue import CATALOGUE
    from pegflex_model.conversions import material_to_msg, pack_mesh
    from pegflex_model.scans import dense
    from pegflex_msgs.msg import ScannedObject
    obj = CATALOGUE['strip_60']
    v, f = dense(obj.mesh.vertices, obj.mesh.faces, target_faces=faces)
    scan = ScannedObject(object_id='dense', material=material_to_msg(obj.material),
                         grasp_depth=obj.grasp_depth)
    scan.mesh_vertices, scan.mesh_triangles = pack_mesh(v, f)
    return scan, int(f.shape[0])


def echo() -> int:
    """Republish every /bench/bytes_in UInt8MultiArray on /bench/bytes_out (the round trip)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt8MultiArray
    rclpy.init()
    node = rclpy.create_node('bench_cell_echo')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    out = node.create_publisher(UInt8MultiArray, '/bench/bytes_out', qos)
    node.create_subscription(UInt8MultiArray, '/bench/bytes_in', out.publish, qos)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    return 0


def run_dense(count: int, faces: int, exe: Callable[[str, str], str], params: str) -> Dict:
    """
    Time ``count`` dense scans, published -> /pegflex/features received, one at a time.

    Against, in the same run and interleaved scan by scan, the round trip of a uint8[]
    message (std_msgs/UInt8MultiArray) of the scan's serialised size through an echo node in
    a process of its own. Returns {'scan': ms list, 'bytes': ms list, 'size': bytes, 'faces',
    'matched', 'log'}.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from pegflex_msgs.msg import ObjectFeatures, ScannedObject
    from std_msgs.msg import UInt8MultiArray
    scan, faces = dense_scan(faces)
    size = len(serialize_message(scan))
    payload = UInt8MultiArray()
    payload.data = bytes(size)
    log = tempfile.NamedTemporaryFile('w+', suffix='.log', delete=False)
    argvs = [[exe('pegflex_model', name), '--ros-args', '--params-file', params]
             for name in ('deformation_node', 'feature_node')]
    argvs.append([sys.executable, os.path.abspath(__file__), '--echo'])
    procs = [subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                              start_new_session=True) for argv in argvs]
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    result = {'scan': [], 'bytes': [], 'size': size, 'faces': faces, 'matched': False,
              'log': log.name}
    arrived = {}
    event = threading.Event()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_cell_dense', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)

    def on(key: str) -> Callable:
        def got(msg) -> None:
            arrived.setdefault(key(msg), time.monotonic())
            event.set()
        return got
    try:
        features = node.create_subscription(ObjectFeatures, '/pegflex/features',
                                            on(lambda m: m.object_id), qos)
        back = node.create_subscription(UInt8MultiArray, '/bench/bytes_out',
                                        on(lambda m: 'bytes'), qos)
        publisher = node.create_publisher(ScannedObject, '/pegflex/scan', qos)
        bytes_out = node.create_publisher(UInt8MultiArray, '/bench/bytes_in', qos)
        spinner.start()
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and all(p.poll() is None for p in procs):
            readers = node.get_subscriptions_info_by_topic('/pegflex/deformation')
            if (matched(node, publisher, 'deformation_node')
                    and published_by(features, node, 'feature_node')
                    and 'feature_node' in {info.node_name for info in readers}
                    and matched(node, bytes_out, 'bench_cell_echo')
                    and published_by(back, node, 'bench_cell_echo')):
                result['matched'] = True
                break
            time.sleep(0.05)
        if not result['matched']:
            return result

        def once(publish: Callable, key: str) -> float:
            event.clear()
            arrived.pop(key, None)
            started = time.monotonic()
            publish()
            limit = started + 30.0
            while key not in arrived and time.monotonic() < limit:
                event.wait(0.1)
                event.clear()
            return (arrived[key] - started) * 1e3 if key in arrived else float('nan')
        for i in range(count + 1):          # the first of each is a warm-up, not counted
            scan.object_id = f'dense{os.getpid()}-{i:03d}'
            took_scan = once(lambda: publisher.publish(scan), scan.object_id)
            took_bytes = once(lambda: bytes_out.publish(payload), 'bytes')
            if i:
                result['scan'].append(took_scan)
                result['bytes'].append(took_bytes)
            time.sleep(0.1)
        return result
    finally:
        _tear_down(executor, spinner, node, context, procs)


def dense_section(count: int, result: Dict) -> List[str]:
    """Return the page's Dense scan section (markdown lines) from ``run_dense``'s result."""
    head = ['## Dense scan', '',
            f"strip_60 scanned at {result['faces']} faces (pegflex_model.scans.dense), packed "
            f"(mesh_vertices / mesh_triangles), {result['size'] / 1e6:.2f} MB serialised, "
            'published by a node of this script to a deformation_node and a feature_node in '
            "processes of their own (the cell's parameters), one scan at a time: publish -> "
            '/pegflex/features received. Against, interleaved in the same run, the round trip '
            'of a std_msgs/UInt8MultiArray of the same serialised size through an echo node '
            'in a process of its own. Goal (issue #12 item 6): scan p50 at most 3x the round '
            f'trip p50. n = {count} each, after one warm-up of each.', '']
    if not result['matched']:
        return head + ['The nodes were not matched within 60 s; nothing was published '
                       f"(see {result['log']}).", '']
    scan, echo_ms = np.array(result['scan']), np.array(result['bytes'])
    rows = []
    for name, v in (('scan published -> features received', scan),
                    ('uint8[] round trip, same size', echo_ms)):
        ok = v[np.isfinite(v)]
        rows.append(f'| {name} | {np.percentile(ok, 50):.1f} | {np.percentile(ok, 90):.1f} | '
                    f'{ok.size} of {v.size} |' if ok.size else f'| {name} | - | - | 0 |')
    ratio = np.nanmedian(scan) / np.nanmedian(echo_ms)
    verdict = (f'Ratio of the p50s: {ratio:.2f} (goal <= 3: '
               f'{"met" if ratio <= 3.0 else "MISSED"}).')
    return head + ['| path | p50 [ms] | p90 [ms] | n |', '|---|---:|---:|---:|'] + rows + [
        '', verdict, '']


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--objects', type=int, default=30, help='scans to time')
    parser.add_argument('--period', type=float, default=4.0,
                        help='[s] between scans: longer than a cycle, so each scan finds the '
                             'arm idle')
    parser.add_argument('--separate', action='store_true',
                        help='every node in its own process (as launch/cell.launch.py)')
    parser.add_argument('--burst', type=int, default=50,
                        help='scans in the burst case (0 = no burst)')
    parser.add_argument('--burst-rate', type=float, default=100.0,
                        help='[Hz] publish rate of the burst')
    parser.add_argument('--dense', type=int, default=20,
                        help='dense scans timed one at a time (0 = no dense case)')
    parser.add_argument('--dense-faces', type=int, default=50000,
                        help='faces of the dense scan')
    parser.add_argument('--dense-only', action='store_true',
                        help='only the dense case (no cell, no burst); written to --out')
    parser.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--out', default='')
    args = parser.parse_args()
    if args.echo:
        return echo()
    from ament_index_python.packages import get_package_prefix

    def exe(package: str, name: str) -> str:
        return os.path.join(get_package_prefix(package), 'lib', package, name)

    if args.dense_only:
        from pegflex_bringup.store import share_file
        text = '\n'.join([
            '# Cell latency: a dense scan', '',
            f"Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}  ",
            f'Machine: {platform.node()} {platform.machine()}, {cpu()}, Python '
            f'{platform.python_version()}; load average {os.getloadavg()[0]:.2f}  ',
            'Command: `source install/setup.bash && python pegflex_bringup/benchmarks/'
            f'bench_cell.py --dense-only --dense {args.dense} --dense-faces {args.dense_faces}`',
            '', *dense_section(args.dense, run_dense(args.dense, args.dense_faces, exe,
                                                     share_file('config', 'cell.yaml')))])
        print(text)
        out = args.out or 'docs/benchmarks/cell_dense.md'
        os.makedirs(os.path.dirname(out), exist_ok=True)
        with open(out, 'w') as f:
            f.write(text)
        return 0
    log = tempfile.NamedTemporaryFile('w+', suffix='.log', delete=False)
    scanner_args = ['-p', "objects:=['strip_40','strip_60','strip_80']", '-p', 'loop:=true',
                    '-p', f'period:={args.period}']
    if args.separate:  # every node in its own process, as the launch file starts them
        from pegflex_bringup.store import prepare_store, share_file
        from pegflex_learning.shipped import dataset_path
        store = prepare_store('', dataset_path())
        argvs = [[exe(p, e), '--ros-args', '--params-file', share_file('config', 'cell.yaml')]
                 + extra for p, e, extra in (
                     ('pegflex_model', 'deformation_node', []),
                     ('pegflex_model', 'feature_node', []),
                     ('pegflex_learning', 'density_server', ['-p', f'store_path:={store}']),
                     ('pegflex_executor', 'trajectory_node', []),
                     ('pegflex_sim', 'arm_sim', []),
                     ('pegflex_executor', 'coordinator', []),
                     ('pegflex_sim', 'scanner', scanner_args))]
    else:
        argvs = [[exe('pegflex_bringup', 'cell'), '--ros-args'] + scanner_args]
    procs = [subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                              start_new_session=True) for argv in argvs]
    cell = procs[-1]
    rows = []
    deadline = time.monotonic() + 30 + (args.period + 10) * args.objects
    try:
        while len(rows) < args.objects and time.monotonic() < deadline and cell.poll() is None:
            time.sleep(0.5)
            with open(log.name) as f:
                rows = [m for m in (LINE.search(line) for line in f) if m]
    finally:
        for proc in procs:
            os.killpg(proc.pid, signal.SIGINT)
        for proc in procs:
            proc.wait(30)
    if len(rows) < args.objects:
        print(f'only {len(rows)} objects finished; see {log.name}', file=sys.stderr)
        return 1
    values = {s: [] for s in STAGES}
    for match in rows[:args.objects]:
        for item in match.group(3).split():
            name, _, ms = item.partition('=')
            if name in values:
                values[name].append(float(ms.rstrip('ms')))
    burst = []
    if args.burst > 0:
        from pegflex_bringup.store import share_file
        burst = burst_section(args.burst, args.burst_rate,
                              run_burst(args.burst, args.burst_rate, exe,
                                        share_file('config', 'cell.yaml')))
    if args.dense > 0:
        from pegflex_bringup.store import share_file
        burst += dense_section(args.dense, run_dense(args.dense, args.dense_faces, exe,
                                                     share_file('config', 'cell.yaml')))
    successes = sum(m.group(2) == 'success' for m in rows[:args.objects])
    table = ['| stage | p50 [ms] | p90 [ms] | n |', '|---|---:|---:|---:|']
    for stage in STAGES:
        v = np.array(values[stage])
        if len(v):
            table.append(f'| {stage} | {np.percentile(v, 50):.1f} | {np.percentile(v, 90):.1f} '
                         f'| {len(v)} |')
    text = '\n'.join([
        "# Cell latency (%s, the paper's three strips in a loop)"
        % ('every node in its own process' if args.separate else 'one-process cell'), '',
        f"Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}  ",
        f'Machine: {platform.node()} {platform.machine()}, {cpu()}, Python '
        f'{platform.python_version()}  ',
        'Command: `source install/setup.bash && python pegflex_bringup/benchmarks/'
        f'bench_cell.py --objects {args.objects} --period {args.period}'
        f"{' --separate' if args.separate else ''}"
        f" --burst {args.burst}{f' --burst-rate {args.burst_rate:g}' if args.burst else ''}"
        f' --dense {args.dense}`',
        '',
        "scan_to_plan: from the scan's arrival at the coordinator (the arm idle) to the planned "
        'trajectory: model and features (deformation_node and feature_node on the topic '
        "path), control_point and plan (service calls), the arm's motion excluded. "
        'Goal: scan_to_plan p50 <= 100 ms.', '',
        *table, '', f'{successes} of {args.objects} objects inserted.', '', *burst])
    print(text)
    out = args.out or ('docs/benchmarks/cell_separate.md' if args.separate
                       else 'docs/benchmarks/cell.md')
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, 'w') as f:
        f.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
