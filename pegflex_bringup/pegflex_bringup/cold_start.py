# SPDX-License-Identifier: Apache-2.0
"""
cold_start: start the cell from cold, again and again, and check that nothing was lost.

    ros2run pegflex_bringup cold_start [--runs 10] [--layout both|cell|processes]
        [--objects strip_40 strip_60 strip_80] [--report docs/benchmarks/cold_start.md]

A run starts the cell recording (``record:=true``) with no process of it running before, in
one of its two layouts: ``cell`` (the one-process ``cell``) or ``processes`` (every node of
pegflex_bringup.layout.NODES and the recorder as a process of its own, with cell.yaml, as
cell.launch.py starts them; launch itself is not needed). It waits until the coordinator has
logged an outcome for every object, stops the cell with SIGINT and reads the bag. A run
passes when the bag holds every object's scan, model (/pegflex/deformation), features and
outcome, and no cell_status of the run says ``fallback`` (the coordinator asked a service
because a topic's message did not come within its topic_wait). Runs use the caller's
ROS_DOMAIN_ID, one after another; the store is the shipped dataset's cache (prepare_store).

Prints one line per run; ``--report`` also writes a page with the date and machine. Exits 1
when any run failed a check (each failure is named), 0 otherwise.
"""

import argparse
from dataclasses import dataclass, field
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional, Sequence, Tuple

LAYOUTS = ('cell', 'processes')
#: the coordinator's log line of one handled object: "<object id>: success|FAILED ..."
OUTCOME_LINE = re.compile(r'\]: (\S+): (success|FAILED) ')
RUN_TIMEOUT = 180.0


@dataclass
class Run:
    """What one cold start showed."""

    layout: str
    index: int
    seconds: float = float('nan')      # from the first process start to the last outcome
    scans: int = 0
    models: int = 0
    features: int = 0
    outcomes: int = 0
    successes: int = 0
    fallbacks: List[str] = field(default_factory=list)
    problems: List[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.problems


def _executable(package: str, executable: str) -> str:
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix(package), 'lib', package, executable)


def _commands(layout: str, objects: Sequence[str], bag: str, store: str) -> List[List[str]]:
    """Return the argv of each process of one layout."""
    from pegflex_bringup.layout import NODES, scan_readers
    from pegflex_bringup.store import share_file
    listed = '[' + ','.join(f"'{o}'" for o in objects) + ']'
    if layout == 'cell':
        return [[_executable('pegflex_bringup', 'cell'), '--ros-args', '-p', 'record:=true',
                 '-p', f'output:={bag}', '-p', f'store_path:={store}',
                 '-p', f'objects:={listed}']]
    config = share_file('config', 'cell.yaml')
    readers = '[' + ','.join(f"'{n}'" for n in scan_readers(True)) + ']'
    extra = {'density_server': ['-p', f'store_path:={store}'],
             'scanner': ['-p', f'objects:={listed}', '-p', f'wait_for_nodes:={readers}'],
             'recorder': ['-p', f'output:={bag}']}
    return [[_executable(package, executable), '--ros-args', '--params-file', config]
            + extra.get(executable, [])
            for package, executable in list(NODES) + [('pegflex_executor', 'recorder')]]


def _stop(procs: List[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 30.0
    for proc in procs:
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _recorded_endings(bag: str) -> Tuple[set, set]:
    """Return the object ids with an outcome and with a final status in the bag so far."""
    from pegflex_executor.bag import message_class, read_bag
    from rclpy.serialization import deserialize_message
    outcomes, finished = set(), set()
    if not os.path.exists(bag):
        return outcomes, finished
    try:
        recorded = read_bag(bag, ['/pegflex/outcome', '/pegflex/cell_status'])
    except ValueError:
        return outcomes, finished    # not even the header written yet
    for m in recorded.messages:
        msg = deserialize_message(m.data, message_class(m.type_name))
        if m.topic == '/pegflex/outcome':
            outcomes.add(msg.object_id)
        elif msg.stage in ('done', 'failed'):
            finished.add(msg.object_id)
    return outcomes, finished


def _wait_for_bag(bag: str, objects: int, deadline: float) -> None:
    """Wait (until ``deadline``, monotonic) for every outcome and final status in the bag."""
    while time.monotonic() < deadline:
        outcomes, finished = _recorded_endings(bag)
        if len(outcomes) >= objects and len(finished) >= objects:
            return
        time.sleep(0.25)


def _check_bag(run: Run, bag: str, objects: int) -> None:
    from pegflex_executor.bag import message_class, read_bag
    from rclpy.serialization import deserialize_message
    topics = ('/pegflex/scan', '/pegflex/deformation', '/pegflex/features', '/pegflex/outcome')
    ids: Dict[str, set] = {t: set() for t in topics}
    recorded = read_bag(bag, list(ids) + ['/pegflex/cell_status'])
    for m in recorded.messages:
        msg = deserialize_message(m.data, message_class(m.type_name))
        if m.topic == '/pegflex/cell_status':
            if 'fallback' in msg.message:
                run.fallbacks.append(f'{msg.object_id}: {msg.message}')
            continue
        ids[m.topic].add(msg.object_id)
        if m.topic == '/pegflex/outcome' and msg.success:
            run.successes += 1
    run.scans, run.models = len(ids['/pegflex/scan']), len(ids['/pegflex/deformation'])
    run.features, run.outcomes = len(ids['/pegflex/features']), len(ids['/pegflex/outcome'])
    if recorded.truncated:
        run.problems.append('the bag is truncated (the recorder did not close it)')
    for topic, found in ids.items():
        if len(found) != objects:
            run.problems.append(f'{topic}: {len(found)} of {objects} objects in the bag')
    for topic in ('/pegflex/deformation', '/pegflex/features', '/pegflex/outcome'):
        if ids[topic] - ids['/pegflex/scan']:
            run.problems.append(f'{topic} has objects the bag has no scan of: '
                                f'{sorted(ids[topic] - ids["/pegflex/scan"])}')
    if run.fallbacks:
        run.problems.append(f'{len(run.fallbacks)} fallback(s): {run.fallbacks[0]}')


def cold_start(layout: str, index: int, objects: Sequence[str], store: str,
               workdir: str) -> Run:
    """Start the cell from cold once in ``layout``, wait for every outcome, stop, check."""
    run = Run(layout, index)
    bag = os.path.join(workdir, f'{layout}-{index}.mcap')
    logs, procs = [], []
    started = time.monotonic()
    try:
        for k, argv in enumerate(_commands(layout, objects, bag, store)):
            log = open(os.path.join(workdir, f'{layout}-{index}-{k}.log'), 'w+b')
            logs.append(log)
            procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL))
        done: set = set()
        while len(done) < len(objects):
            if time.monotonic() - started > RUN_TIMEOUT:
                run.problems.append(f'{len(done)} of {len(objects)} outcomes logged within '
                                    f'{RUN_TIMEOUT:g} s')
                break
            ended = [p.args[0] for p in procs if p.poll() is not None]
            if ended:
                run.problems.append(f'{os.path.basename(ended[0])} exited during the run')
                break
            time.sleep(0.2)
            for log in logs:
                with open(log.name, 'rb') as f:
                    done |= {m.group(1) for m in OUTCOME_LINE.finditer(
                        f.read().decode(errors='replace'))}
        run.seconds = time.monotonic() - started
        if len(done) == len(objects):
            # the outcomes were published before they were logged; stop once the bag has
            # them and each object's final status (the recorder closes a chunk at least every
            # flush_period), not while they are still in flight to the recorder
            _wait_for_bag(bag, len(objects), started + RUN_TIMEOUT)
    finally:
        _stop(procs)
        for log in logs:
            log.close()
    if os.path.exists(bag):
        _check_bag(run, bag, len(objects))
    else:
        run.problems.append('no bag was written')
    if not run.passed:
        run.problems.append(f'logs: {os.path.join(workdir, f"{layout}-{index}-*.log")}')
    return run


def line(run: Run) -> str:
    """Return one run as a line of the table."""
    verdict = 'pass' if run.passed else 'FAIL: ' + '; '.join(run.problems)
    return (f'| {run.layout} | {run.index} | {run.seconds:.1f} | {run.scans} | {run.models} | '
            f'{run.features} | {run.outcomes} | {run.successes} | {len(run.fallbacks)} | '
            f'{verdict} |')


HEADER = ('| layout | run | s to last outcome | scans | models | features | outcomes | '
          'successes | fallbacks | verdict |\n|---|---|---|---|---|---|---|---|---|---|')


def summary(runs: List[Run]) -> str:
    """Return how many cold starts of each layout passed."""
    return '; '.join(f'{layout}: {sum(r.passed for r in runs if r.layout == layout)} of '
                     f'{sum(r.layout == layout for r in runs)} cold starts passed'
                     for layout in sorted({r.layout for r in runs}))


def report(runs: List[Run], objects: Sequence[str], load: str = '') -> str:
    """Return the markdown page of a set of runs (date, machine, command, table, summary)."""
    from pegflex_common.machine import cpu_model
    layouts = sorted({r.layout for r in runs})
    layout = 'both' if len(layouts) > 1 else layouts[0]
    return '\n'.join([
        '# Cold starts of the cell', '',
        f'Date: {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}; machine: {cpu_model()}, '
        f'{os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.2f} when written '
        f'({load} at the first run).', '',
        'Command: `ros2run pegflex_bringup cold_start --runs '
        f'{max(r.index for r in runs)} --layout {layout} --objects '
        f'{" ".join(objects)} --report <this page>` (pegflex_bringup/cold_start.py).', '',
        'Each run starts the cell recording with none of its processes running before, waits '
        'for every outcome, stops it with SIGINT and reads the bag: a run passes when the bag '
        "holds every object's scan, model, features and outcome and no cell_status says "
        '`fallback`.', '',
        f'**{summary(runs)}.**', '', HEADER] + [line(r) for r in runs]) + '\n'


def main(argv: Optional[List[str]] = None) -> int:
    """Run the cold starts; exit 1 when any failed its checks."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--runs', type=int, default=10, help='cold starts per layout')
    parser.add_argument('--layout', choices=LAYOUTS + ('both',), default='both')
    parser.add_argument('--objects', nargs='+', default=['strip_40', 'strip_60', 'strip_80'])
    parser.add_argument('--report', default='', help='also write the markdown page here')
    parser.add_argument('--workdir', default='', help="logs and bags ('' = a temporary "
                        'folder, kept when a run fails)')
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f'--runs must be at least 1, got {args.runs}')
    from pegflex_bringup.store import prepare_store
    from pegflex_learning.shipped import dataset_path
    store = prepare_store('', dataset_path())
    workdir = args.workdir or tempfile.mkdtemp(prefix='pegflex-cold-start-')
    os.makedirs(workdir, exist_ok=True)
    layouts = LAYOUTS if args.layout == 'both' else (args.layout,)
    runs: List[Run] = []
    load = f'{os.getloadavg()[0]:.2f}'
    print(HEADER, flush=True)
    for layout in layouts:
        for index in range(1, args.runs + 1):
            runs.append(cold_start(layout, index, args.objects, store, workdir))
            print(line(runs[-1]), flush=True)
    if args.report:
        with open(args.report, 'w') as f:
            f.write(report(runs, args.objects, load))
    print(summary(runs), flush=True)
    failed = [r for r in runs if not r.passed]
    if not failed and not args.workdir:
        import shutil
        shutil.rmtree(workdir, ignore_errors=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
