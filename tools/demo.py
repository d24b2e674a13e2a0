# SPDX-License-Identifier: Apache-2.0
"""
The `make demo` job: the paper's Table 2, then the whole cell on seven objects.

1. ``validate``: every beam model's maximum deflection of the 40/60/80 mm strips beside the
   paper's measured values (Table 2).
2. The one-process ``cell`` (scanner, deformation_node, feature_node, density_server with the
   shipped density of the paper's strips, trajectory_node, arm_sim, coordinator, recorder) on the
   paper's three strips and four objects the density was never learned on; a table of the
   outcomes (features, control point, success, minimal clearance, cycle time), the recorded bag,
   a side view of each insertion drawn from the bag (``pegflex_sim plot_insertion``: the plate
   and hole, the modelled object at P0, along the path and at depth, the minimal clearance
   where it occurs) and a pybullet camera snapshot (PNG) of each, all under ``log/demo/``.
"""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from typing import Dict, List

OBJECTS = ['strip_40', 'strip_60', 'strip_80',                      # learned on
           'strip_50', 'strip_70', 'strip_80_tapered', 'strip_80_notched']  # never seen
LEARNED = {'strip_40', 'strip_60', 'strip_80'}
OUT = os.path.join('log', 'demo')


def ros_executable(package: str, executable: str) -> str:
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix(package), 'lib', package, executable)


def save_png(image, path: str) -> None:
    import numpy as np
    from PIL import Image
    pixels = np.frombuffer(bytes(image.data), dtype=np.uint8).reshape(
        image.height, image.width, -1)[:, :, :3]
    Image.fromarray(pixels).resize((image.width * 3, image.height * 3)).save(path)


class Observer:
    """Collect outcomes, stage times and camera frames from the running cell."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from pegflex_common.qos import LATCHED_EVENTS, topic_qos
        from rclpy.qos import qos_profile_sensor_data
        from pegflex_msgs.msg import CellStatus, InsertionOutcome, ScannedObject
        from sensor_msgs.msg import Image
        rclpy.init()
        self.node = rclpy.create_node('pegflex_demo')
        self.outcomes: List = []
        self.first_seen: Dict[str, float] = {}
        self.done_at: Dict[str, float] = {}
        self.inserting = ''
        self.frames: Dict[str, object] = {}
        # the cell's latched profile: outcomes published before this node matched arrive too
        self.node.create_subscription(InsertionOutcome, '/pegflex/outcome',
                                      self.outcomes.append, LATCHED_EVENTS)
        self.node.create_subscription(CellStatus, '/pegflex/cell_status', self._on_status,
                                      LATCHED_EVENTS)
        self.node.create_subscription(Image, '/pegflex/camera/image_raw', self._on_image,
                                      qos_profile_sensor_data)
        # the scanner starts once this subscription is matched too (run_cell's min_subscribers),
        # so the first object's status and camera frames reach the observer as they happen: it
        # had matched the cell after strip_40's insertion in 2 of 3 cold runs (its latched
        # statuses then came at once, cycle 0.00 s, and no snapshot)
        self.node.create_subscription(ScannedObject, '/pegflex/scan', lambda _: None,
                                      topic_qos('/pegflex/scan'))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_status(self, status) -> None:
        now = time.monotonic()
        if status.stage == 'model':  # handling starts (time in the queue excluded)
            self.first_seen.setdefault(status.object_id, now)
        if status.stage == 'insert':
            self.inserting = status.object_id
        if status.stage in ('done', 'failed'):
            self.done_at[status.object_id] = now
            self.inserting = ''

    def _on_image(self, image) -> None:
        if self.inserting:
            self.frames[self.inserting] = image

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.thread.join(5)
        self.node.destroy_node()
        rclpy.try_shutdown()


def table2() -> None:
    print("== Table 2: maximum deflection of the paper's strips (pegflex_model validate) ==")
    subprocess.run([ros_executable('pegflex_model', 'validate')], check=True)


def run_cell() -> int:
    os.makedirs(OUT, exist_ok=True)
    bag = os.path.join(OUT, 'cell.mcap')
    if os.path.exists(bag):
        os.remove(bag)
    objects = '[' + ', '.join(f"'{o}'" for o in OBJECTS) + ']'
    print(f'\n== The cell on {len(OBJECTS)} objects ({len(OBJECTS) - len(LEARNED)} never '
          'learned on), one process ==')
    observer = Observer()
    from pegflex_bringup.layout import scan_readers
    readers = len(scan_readers(True)) + 1       # the cell's readers of the scans and this one
    log = open(os.path.join(OUT, 'cell.log'), 'w')
    cell = subprocess.Popen([ros_executable('pegflex_bringup', 'cell'), '--ros-args',
                             '-p', f'objects:={objects}', '-p', 'period:=1.0',
                             '-p', f'min_subscribers:={readers}',
                             '-p', 'record:=true', '-p', f'output:={bag}',
                             '-p', 'camera:=true', '-p', 'camera_rate:=8.0'],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 300
    try:
        while len(observer.outcomes) < len(OBJECTS) and time.monotonic() < deadline:
            if cell.poll() is not None:
                print(f'the cell exited early ({cell.returncode}); see {log.name}')
                observer.close()
                return 1
            time.sleep(0.2)
        time.sleep(1.5)
    finally:
        if cell.poll() is None:
            os.killpg(cell.pid, signal.SIGINT)
            cell.wait(30)
        log.close()
    observer.close()
    latency = {}  # the coordinator's per-object stage line: 'oid: ... | model=1.2ms ...'
    with open(log.name) as f:
        for line in f:
            match = re.search(r'\[coordinator\]: (\S+): .*\| (.*)$', line)
            if match:
                items = (item.partition('=') for item in match.group(2).split())
                latency[match.group(1)] = {k: float(v.rstrip('ms')) for k, _, v in items}
    print(f"{'object':18s} {'seen':5s} {'|f|':>6s}  {'cp (x, z, pitch)':22s} {'result':8s} "
          f"{'clearance':>10s} {'model->plan':>11s} {'cycle':>7s}")
    failed = 0
    for outcome in observer.outcomes:
        oid = outcome.object_id
        name = oid.rsplit('-', 1)[0]
        cp = outcome.control_point
        norm = sum(v * v for v in outcome.features) ** 0.5
        cycle = observer.done_at.get(oid, 0) - observer.first_seen.get(oid, 0)
        clearance = ('%.2f mm' % (outcome.min_clearance * 1e3)) if outcome.success else '-'
        stages = latency.get(oid, {})  # model..plan once handled (time in the queue excluded)
        to_plan = sum(stages.get(k, 0.0) for k in ('model', 'features', 'control_point', 'plan'))
        to_plan = f'{to_plan:.0f} ms' if stages else '-'
        print(f"{name:18s} {'yes' if name in LEARNED else 'no':5s} {norm:6.3f}  "
              f'({cp.x:5.2f}, {cp.z:5.2f}, {cp.pitch:5.2f})   '
              f"{'success' if outcome.success else 'FAILED':8s} {clearance:>10s} {to_plan:>11s} "
              f'{cycle:6.2f}s'
              + ('' if outcome.success else f'  {outcome.failure_reason}'))
        failed += not outcome.success
        if oid in observer.frames:
            save_png(observer.frames[oid], os.path.join(OUT, f'{name}.png'))
    missing = len(OBJECTS) - len(observer.outcomes)
    print(f'\n{len(observer.outcomes) - failed} of {len(OBJECTS)} inserted'
          + (f', {missing} without an outcome' if missing else ''))
    print(f'bag: {bag}  (replay: ros2run pegflex_executor replay {bag})')
    views = os.path.join(OUT, 'insertion')
    drawn = subprocess.run([ros_executable('pegflex_sim', 'plot_insertion'), bag,
                            '--out', views], capture_output=True, text=True)
    print(f'side views: {views}/<object_id>.png' if drawn.returncode == 0 else
          f'side views failed: {drawn.stderr.strip()}')
    shots = [o.object_id for o in observer.outcomes if o.object_id in observer.frames]
    print(f'snapshots: {len(shots)} of {len(observer.outcomes)} in {OUT}/<object>.png   '
          f'cell log: {OUT}/cell.log (per-stage latency of each object)')
    return 0 if not missing and drawn.returncode == 0 else 1


def main() -> int:
    table2()
    return run_cell()


if __name__ == '__main__':
    sys.exit(main())
