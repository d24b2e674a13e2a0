# SPDX-License-Identifier: Apache-2.0
"""
Record the bags of ``bags/`` with the one-process cell and write ``bags/README.md`` from them.

Each bag is one queue of objects from the scan to the outcome: the ``cell`` runs with its
defaults (``pegflex_bringup/config/cell.yaml``) and ``record:=true``; one second after the last
outcome it is stopped with SIGINT. Then every bag is read back (``pegflex_executor.bag``) and the
README's tables (outcomes, topics and message counts, sizes, the commit, date and machine) are
written from what the files hold, never typed in.

    make build && source install/setup.bash && python tools/record_bags.py

Run it in an empty ROS domain (it uses ``ROS_DOMAIN_ID``, default 77): the recorder records every
``/pegflex/*`` topic it sees on the graph.
"""

import argparse
import collections
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Tuple

from demo import ros_executable  # tools/ is on sys.path when this script runs

BAGS: List[Tuple[str, List[str], str]] = [
    ('paper_strips', ['strip_40', 'strip_60', 'strip_80'],
     "the paper's strips, the density was learned on them"),
    ('unseen_strips', ['strip_50', 'strip_80_tapered', 'strip_80_notched'],
     "not in the density's data"),
]
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DONE = re.compile(r'\[coordinator\]: (\S+): (success|FAILED)')


def record(name: str, objects: List[str]) -> None:
    """Run the cell on ``objects`` with the recorder on; stop it after the last outcome."""
    path = os.path.join(ROOT, 'bags', f'{name}.mcap')
    if os.path.exists(path):
        os.remove(path)
    log = tempfile.NamedTemporaryFile('w+', prefix=f'{name}-', suffix='.log', delete=False)
    listed = '[' + ','.join(f"'{o}'" for o in objects) + ']'
    cell = subprocess.Popen([ros_executable('pegflex_bringup', 'cell'), '--ros-args',
                             '-p', 'record:=true', '-p', f'output:={path}',
                             '-p', f'objects:={listed}'],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 120
    done: List[str] = []
    try:
        while len(done) < len(objects):
            if cell.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f'{name}: the cell ended or timed out after {len(done)} of '
                                 f'{len(objects)} objects; see {log.name}')
            time.sleep(0.2)
            with open(log.name) as f:
                done = [m.group(1) for m in (DONE.search(line) for line in f) if m]
        time.sleep(1.0)
    finally:
        if cell.poll() is None:
            os.killpg(cell.pid, signal.SIGINT)
            cell.wait(30)
    print(f'{name}: {len(done)} objects recorded into {os.path.relpath(path, ROOT)} '
          f'(cell exit code {cell.returncode}; log {log.name})')


def summary(name: str) -> Dict:
    """Read a bag back: size, topics with counts and types, span, outcomes."""
    from pegflex_executor.bag import read_bag
    from pegflex_msgs.msg import InsertionOutcome
    from rclpy.serialization import deserialize_message
    path = os.path.join(ROOT, 'bags', f'{name}.mcap')
    bag = read_bag(path)
    counts = collections.Counter(m.topic for m in bag.messages)
    outcomes = [deserialize_message(m.data, InsertionOutcome) for m in bag.messages
                if m.topic == '/pegflex/outcome']
    return {'size': os.path.getsize(path), 'messages': len(bag.messages),
            'span': (bag.messages[-1].log_time - bag.messages[0].log_time) / 1e9,
            'counts': sorted(counts.items()), 'types': bag.topics(), 'outcomes': outcomes,
            'truncated': bag.truncated}


def readme(summaries: Dict[str, Dict], commit: str) -> str:
    total = sum(s['size'] for s in summaries.values())
    rows = [f"| `{name}.mcap` | {', '.join(f'`{o}`' for o in objects)} ({what}) | "
            f"{summaries[name]['size'] / 1e3:.0f} KB | {summaries[name]['messages']} | "
            f"{summaries[name]['span']:.1f} s |" for name, objects, what in BAGS]
    outcomes = []
    for name, _, _ in BAGS:
        for o in summaries[name]['outcomes']:
            cp = o.control_point
            outcomes.append(f"| {name} | {o.object_id} | {'yes' if o.success else 'no'} | "
                            f'{o.min_clearance * 1e3:.2f} | '
                            f'{cp.x:.3f}, {cp.z:.3f}, {cp.pitch:.3f} |')
    topics = []
    for name, _, _ in BAGS:
        s = summaries[name]
        lines = [f"{n:6d}  {t}  [{s['types'][t]}]" for t, n in s['counts']]
        lines.append(f"{s['messages']:6d}  messages, {s['span']:.1f} s")
        topics += [f'`{name}.mcap`:', '', '```', *lines, '```', '']
    stamp = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    machine = f'{platform.node()} {platform.machine()}, Python {platform.python_version()}'
    with open(os.path.join(HERE, 'bags_readme.md')) as f:
        template = f.read()
    return template.format(total=f'{total / 1e3:.0f} KB', bags='\n'.join(rows),
                           outcomes='\n'.join(outcomes), topics='\n'.join(topics).rstrip(),
                           commit=commit, date=stamp, machine=machine)


def main() -> int:
    argparse.ArgumentParser(description=__doc__.split('\n\n')[0]).parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', '77')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(['git', 'status', '--porcelain', '--', 'pegflex_model',
                            'pegflex_learning', 'pegflex_executor', 'pegflex_sim', 'pegflex_msgs'],
                           cwd=ROOT, capture_output=True, text=True).stdout.strip()
    if dirty:
        print('warning: the packages have uncommitted changes; the README names the commit '
              'with "+ local changes"', file=sys.stderr)
        commit += ' + local changes'
    for name, objects, _ in BAGS:
        record(name, objects)
    summaries = {name: summary(name) for name, _, _ in BAGS}
    with open(os.path.join(ROOT, 'bags', 'README.md'), 'w') as f:
        f.write(readme(summaries, commit))
    print('bags/README.md written')
    return 0


if __name__ == '__main__':
    sys.exit(main())
