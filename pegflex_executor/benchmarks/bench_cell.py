# SPDX-License-Identifier: Apache-2.0
"""
Cell latency: from a scan being handled to its trajectory being planned, per stage.

Runs the one-process ``cell`` on the paper's three strips in a loop (``--objects`` scans in
all, the shipped density) and reads the coordinator's per-object latency line: model,
features, control_point, plan and scan_to_plan (the four service calls, the arm's motion
excluded; a scan that waits in the queue while the arm inserts the previous object starts its
clock when the coordinator takes it). Prints p50/p90 per stage and writes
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
    parser.add_argument('--out', default='docs/benchmarks/cell.md')
    args = parser.parse_args()
    from ament_index_python.packages import get_package_prefix
    exe = os.path.join(get_package_prefix('pegflex_executor'), 'lib', 'pegflex_executor', 'cell')
    log = tempfile.NamedTemporaryFile('w+', suffix='.log', delete=False)
    cell = subprocess.Popen([exe, '--ros-args', '-p', "objects:=['strip_40','strip_60','strip_80']",
                             '-p', 'loop:=true', '-p', 'period:=0.2'],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    rows = []
    deadline = time.monotonic() + 30 + 10 * args.objects
    try:
        while len(rows) < args.objects and time.monotonic() < deadline and cell.poll() is None:
            time.sleep(0.5)
            with open(log.name) as f:
                rows = [m for m in (LINE.search(line) for line in f) if m]
    finally:
        os.killpg(cell.pid, signal.SIGINT)
        cell.wait(30)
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
        '# Cell latency (one-process cell, the paper\'s three strips in a loop)', '',
        f"Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}  ",
        f'Machine: {platform.node()} {platform.machine()}, {cpu()}, Python '
        f'{platform.python_version()}  ',
        'Command: `source install/setup.bash && python pegflex_executor/benchmarks/'
        f'bench_cell.py --objects {args.objects}`', '',
        'scan_to_plan = model + features + control_point + plan and the coordinator\'s own '
        'work, from the moment the coordinator takes the scan (the arm\'s motion excluded). '
        'Goal: scan_to_plan p50 <= 100 ms.', '',
        *table, '', f'{successes} of {args.objects} objects inserted.', ''])
    print(text)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, 'w') as f:
        f.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
