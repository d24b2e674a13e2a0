# SPDX-License-Identifier: Apache-2.0
"""
``scanner``: publishes /pegflex/scan for a queue of objects, periodically or on request.

Scans (periodic or on request) start once /pegflex/scan has matched ``min_subscribers`` (1)
subscriptions and every node named in ``wait_for_nodes`` has a subscription on it
(``wait_for_subscriber``, default true): the cell names the nodes its configuration needs
(deformation_node, coordinator, and the recorder when recording; pegflex_bringup.layout), so
no scan is published before they listen. When the queue is done (loop false) the node says so
once at INFO, stops its timer and keeps serving /pegflex/scan_next, which then answers
success=false with that message.
"""

from typing import Optional

from pegflex_common.executor import run_node, StartupRefused
from pegflex_common.qos import STREAM_QOS
from pegflex_msgs.msg import ScannedObject
from pegflex_sim.conversions import MESH_ENCODINGS, scanned_object_msg
from pegflex_sim.objects import ObjectError
from pegflex_sim.scanner import ScanQueue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger


class Scanner(Node):
    """A 3-D scanner over the conveyor: one ScannedObject per object in the queue."""

    def __init__(self, **kwargs) -> None:
        super().__init__('scanner', **kwargs)
        d = self.declare_parameter
        d('objects', ['strip_40', 'strip_60', 'strip_80'], ParameterDescriptor(
            description='catalogue names or mesh files (STL, OBJ, PLY), scanned in order',
            read_only=True))
        d('folder', '', ParameterDescriptor(description='folder whose meshes join the queue',
                                            read_only=True))
        d('period', 0.0, ParameterDescriptor(
            description='[s] between scans; 0 = only on request (/pegflex/scan_next)',
            read_only=True, floating_point_range=[FloatingPointRange(from_value=0.0,
                                                                     to_value=3600.0)]))
        d('loop', False, ParameterDescriptor(description='restart the queue when done',
                                             read_only=True))
        d('noise', 0.0, ParameterDescriptor(description='[m] sigma of the vertex noise',
                                            read_only=True,
                                            floating_point_range=[FloatingPointRange(
                                                from_value=0.0, to_value=0.01)]))
        d('seed', 0, ParameterDescriptor(description='seed of the scan noise', read_only=True))
        d('mesh_unit', 'm', ParameterDescriptor(
            description="unit of the mesh files: m | mm | inch (a mesh's sidecar unit wins)",
            read_only=True))
        d('frame_id', 'scanner', ParameterDescriptor(description='frame of the mesh vertices',
                                                     read_only=True))
        d('mesh_encoding', 'packed', ParameterDescriptor(
            description='how the mesh goes into ScannedObject: packed (mesh_vertices, '
                        'mesh_triangles: no Python object per vertex) | shape_msgs (mesh)',
            read_only=True))
        d('wait_for_subscriber', True, ParameterDescriptor(
            description='periodic scans wait until /pegflex/scan has a subscriber, so the '
                        'first objects are not published into the void', read_only=True))
        d('min_subscribers', 1, ParameterDescriptor(
            description='with wait_for_subscriber: periodic scans wait until /pegflex/scan has '
                        'matched this many subscriptions (e.g. 2: deformation_node and the '
                        'coordinator in separate processes)', read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=100)]))
        d('wait_for_nodes', Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='with wait_for_subscriber: scans also wait until each of these nodes '
                        '(names, in this namespace) has a subscription on /pegflex/scan; '
                        'unset = only min_subscribers', read_only=True))
        p = {n: self.get_parameter(n).value for n in
             ('objects', 'folder', 'period', 'loop', 'noise', 'seed', 'frame_id',
              'wait_for_subscriber', 'min_subscribers', 'mesh_unit', 'mesh_encoding')}
        try:
            p['wait_for_nodes'] = list(self.get_parameter('wait_for_nodes').value)
        except ParameterUninitializedException:
            p['wait_for_nodes'] = []
        if not all(isinstance(n, str) and n and '/' not in n for n in p['wait_for_nodes']):
            raise StartupRefused(f'scanner: wait_for_nodes must be node names (no namespace), '
                                 f'got {p["wait_for_nodes"]!r}')
        if p['mesh_encoding'] not in MESH_ENCODINGS:
            raise StartupRefused(f'scanner: mesh_encoding must be one of '
                                 f'{", ".join(MESH_ENCODINGS)}, got {p["mesh_encoding"]!r}')
        self._encoding = p['mesh_encoding']
        self._wait = p['wait_for_subscriber']
        self._wait_for_nodes = p['wait_for_nodes']
        self._min_subscribers = max(p['min_subscribers'], len(self._wait_for_nodes))
        self._frame = p['frame_id']
        try:
            self._queue = ScanQueue(list(p['objects']), p['folder'], p['loop'], p['noise'],
                                    p['seed'], p['mesh_unit'])
        except ValueError as exc:
            raise StartupRefused(f'scanner: {exc}')
        for problem in self._queue.problems:
            self.get_logger().error(problem)
        # reliable keep-last 100, as deformation_node's and the coordinator's subscriptions: a
        # short period cannot overrun the queue the cell keeps
        self._pub = self.create_publisher(ScannedObject, '/pegflex/scan', STREAM_QOS)
        self.create_service(Trigger, '/pegflex/scan_next', self._on_request)
        self._done_said = False
        self._timer = None
        if p['period'] > 0.0:
            self._timer = self.create_timer(p['period'], self._on_timer)
        self.get_logger().info(f'parameters: {p}; {len(self._queue)} object(s) queued')
        self.get_logger().info('scanner ready')

    def _scan(self) -> Optional[str]:
        """Publish the next object; return what was published, None when the queue is done."""
        scan = self._queue.pop()  # raises ObjectError for a bad entry
        if scan is None:
            return None
        obj = scan.obj
        self._pub.publish(scanned_object_msg(scan.object_id, scan.vertices, obj.faces,
                                             obj.material, obj.grasp_depth,
                                             self.get_clock().now().to_msg(), self._frame,
                                             obj.grasp_end, self._encoding, obj.support))
        return f'scanned {scan.object_id} ({len(scan.vertices)} vertices)'

    def _done(self) -> str:
        """Return why nothing was scanned; say it once at INFO and stop the timer."""
        message = ('the queue is done (set loop to scan it again)' if len(self._queue)
                   else 'the queue is empty (no objects and no meshes in the folder)')
        if self._timer is not None:
            self._timer.cancel()
        if not self._done_said:
            self._done_said = True
            self.get_logger().info(message)
        return message

    def _not_listening(self) -> Optional[str]:
        """Return who is not listening yet on /pegflex/scan (None: scan now)."""
        if not self._wait:
            return None
        matched = self._pub.get_subscription_count()
        readers = {(i.node_namespace, i.node_name)
                   for i in self.get_subscriptions_info_by_topic('/pegflex/scan')}
        namespace = self.get_namespace()
        missing = [n for n in self._wait_for_nodes if (namespace, n) not in readers]
        if matched >= self._min_subscribers and not missing:
            return None
        waiting = f'; waiting for {", ".join(missing)}' if missing else ''
        return (f'/pegflex/scan has {matched} matched subscription(s), min_subscribers is '
                f'{self._min_subscribers}{waiting}')

    def _on_request(self, request: Trigger.Request, response: Trigger.Response):
        not_listening = self._not_listening()
        if not_listening:
            # a scan published now would reach nobody: the object stays on the conveyor
            response.message = f'{not_listening}: nothing scanned, ask again'
            return response
        try:
            scanned = self._scan()
        except ObjectError as exc:
            response.message = str(exc)
            self.get_logger().error(response.message)
            return response
        response.success = scanned is not None
        response.message = scanned if scanned is not None else self._done()
        return response

    def _on_timer(self) -> None:
        if self._not_listening():
            return  # the conveyor holds the objects until the cell listens
        try:
            scanned = self._scan()
        except ObjectError as exc:
            self.get_logger().error(str(exc))
            return
        if scanned is None:
            self._done()
        else:
            self.get_logger().info(scanned)


def main(args=None) -> int:
    """Run the scanner (exit 2: a start-up parameter refused)."""
    return run_node(Scanner, args=args)


if __name__ == '__main__':
    main()
