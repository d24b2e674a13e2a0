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

    source install/setup.bash && python pegflex_executor/benchmarks/bench_cell.py [--objects 30]
"""

import argparse
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time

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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--objects', type=int, default=30, help='scans to time')
    parser.add_argument('--period', type=float, default=4.0,
                        help='[s] between scans: longer than a cycle, so each scan finds the '
                             'arm idle')
    parser.add_argument('--separate', action='store_true',
                        help='every node in its own process (as launch/cell.launch.py)')
    parser.add_argument('--out', default='')
    args = parser.parse_args()
    from ament_index_python.packages import get_package_prefix

    def exe(package: str, name: str) -> str:
        return os.path.join(get_package_prefix(package), 'lib', package, name)

    log = tempfile.NamedTemporaryFile('w+', suffix='.log', delete=False)
    scanner_args = ['-p', "objects:=['strip_40','strip_60','strip_80']", '-p', 'loop:=true',
                    '-p', f'period:={args.period}']
    if args.separate:  # every node in its own process, as the launch file starts them
        from pegflex_executor.cell_node import prepare_store, share_file
        store = prepare_store('', share_file('data', 'paper_strips.npz'))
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
        argvs = [[exe('pegflex_executor', 'cell'), '--ros-args'] + scanner_args]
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
        'Command: `source install/setup.bash && python pegflex_executor/benchmarks/'
        f'bench_cell.py --objects {args.objects} --period {args.period}'
        f"{' --separate' if args.separate else ''}`", '',
        "scan_to_plan: from the scan's arrival at the coordinator (the arm idle) to the planned "
        'trajectory: model and features (deformation_node and feature_node on the topic '
        "path), control_point and plan (service calls), the arm's motion excluded. "
        'Goal: scan_to_plan p50 <= 100 ms.', '',
        *table, '', f'{successes} of {args.objects} objects inserted.', ''])
    print(text)
    out = args.out or ('docs/benchmarks/cell_separate.md' if args.separate
                       else 'docs/benchmarks/cell.md')
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, 'w') as f:
        f.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
