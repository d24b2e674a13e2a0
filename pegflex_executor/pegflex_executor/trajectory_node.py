# SPDX-License-Identifier: Apache-2.0
"""trajectory_node: serve /pegflex/plan_insertion and publish the planned curve."""

from collections import deque
from dataclasses import fields, replace
from typing import Deque, List, Optional

from nav_msgs.msg import Path
from pegflex_common import cell_geometry
from pegflex_common.executor import run_node, validate_start_parameters
from pegflex_common.qos import EVENT_QOS, LATCHED_SCENE
from pegflex_executor.conversions import (control_point_from_msg, markers_msg, model_from_msg,
                                          path_msg, trajectory_to_msg)
from pegflex_executor.trajectory import (DoesNotFit, InvalidControlPoint, InvalidModel,
                                         plan_insertion, PlanningError, TrajectoryLimits,
                                         Unreachable)
from pegflex_msgs.msg import InsertionTrajectory
from pegflex_msgs.srv import PlanInsertion
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.parameter import Parameter
from visualization_msgs.msg import MarkerArray


class TrajectoryNode(Node):
    """Plan rational Bezier insertions from deformation models (PlanInsertion)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory_node', **kwargs)
        self.declare_parameter('cell_geometry_file', '', ParameterDescriptor(
            description="cell geometry YAML; '' = pegflex_common's config/cell_geometry.yaml",
            read_only=True))
        self.declare_parameter('frame_id', 'cell', ParameterDescriptor(
            description='frame of the published trajectory, path and markers', read_only=True))
        self.declare_parameter('beam_model', '', ParameterDescriptor(
            description="beam model for P0; '' = the request's beam_model (auto when empty)"))
        defaults = TrajectoryLimits()
        for f in fields(TrajectoryLimits):
            value = getattr(defaults, f.name)
            descriptor = ParameterDescriptor(description=f.metadata['doc'])
            if isinstance(value, int):
                descriptor.integer_range = [IntegerRange(from_value=2, to_value=10_000_000)]
            else:
                low = -1e3 if f.name == 'min_z' else 0.0
                descriptor.floating_point_range = [FloatingPointRange(from_value=low,
                                                                      to_value=1e3)]
            self.declare_parameter(f.name, value, descriptor)
        validate_start_parameters(self, self._validate)
        self.add_on_set_parameters_callback(self._validate)
        path = self.get_parameter('cell_geometry_file').value
        self._geometry = cell_geometry.load(path or None)
        self._frame = self.get_parameter('frame_id').value
        self._trajectory_pub = self.create_publisher(InsertionTrajectory, '/pegflex/trajectory',
                                                     EVENT_QOS)
        self._path_pub = self.create_publisher(Path, '/pegflex/trajectory_path', LATCHED_SCENE)
        self._markers_pub = self.create_publisher(MarkerArray, '/pegflex/markers', LATCHED_SCENE)
        self._service = self.create_service(PlanInsertion, '/pegflex/plan_insertion',
                                            self._plan)
        # The topics (trajectory, path, markers) go out after the response: building and
        # serialising them costs about half of a plan, which the caller need not wait for. The
        # guard's callback shares the service's (default, mutually exclusive) group, so it runs
        # once the response has been sent, in planning order.
        self._planned: Deque[tuple] = deque()
        self._publish_guard = self.create_guard_condition(self._publish_planned)
        # import the beam solver now, so that the first request does not pay for it
        import pegflex_model.beam  # noqa: F401
        import scipy.optimize  # noqa: F401
        self.get_logger().info(f'geometry {self._geometry}; limits {self._limits()}')
        self.get_logger().info('trajectory_node ready')

    def _limits(self, overrides: Optional[dict] = None) -> TrajectoryLimits:
        values = {f.name: self.get_parameter(f.name).value for f in fields(TrajectoryLimits)}
        return replace(TrajectoryLimits(), **{**values, **(overrides or {})})

    def _validate(self, params: List[Parameter]) -> SetParametersResult:
        names = {f.name for f in fields(TrajectoryLimits)}
        try:
            self._limits({p.name: p.value for p in params if p.name in names})
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _plan(self, request: PlanInsertion.Request,
              response: PlanInsertion.Response) -> PlanInsertion.Response:
        codes = {InvalidControlPoint: PlanInsertion.Response.INVALID_CONTROL_POINT,
                 InvalidModel: PlanInsertion.Response.INVALID_MODEL,
                 Unreachable: PlanInsertion.Response.UNREACHABLE,
                 DoesNotFit: PlanInsertion.Response.DOES_NOT_FIT}
        object_id = request.model.object_id
        try:
            cp = control_point_from_msg(request.control_point)
            section, material, model = model_from_msg(request.model)
            model = self.get_parameter('beam_model').value or model
            traj = plan_insertion(section, material, cp, self._geometry, self._limits(), model)
        except PlanningError as exc:
            response.success = False
            response.error_code = codes.get(type(exc), PlanInsertion.Response.UNREACHABLE)
            response.message = f'{type(exc).__name__}: {exc}'
            self.get_logger().warning(f'plan for {object_id!r} refused: {response.message}')
            return response
        stamp = self.get_clock().now().to_msg()
        response.trajectory = trajectory_to_msg(traj, object_id, stamp, self._frame)
        response.success = True
        response.error_code = PlanInsertion.Response.NONE
        response.message = (f'{len(traj.poses)} poses over {traj.duration:.3f} s, start pitch '
                            f'{traj.start_pitch:.4f} rad ({traj.beam_model})'
                            + (', insertion depth clamped' if traj.depth_clamped else ''))
        self._planned.append((traj, response.trajectory, stamp, request.model.thickness))
        self._publish_guard.trigger()
        self.get_logger().info(f'planned {object_id!r}: {response.message}')
        return response

    def _publish_planned(self) -> None:
        """Publish /pegflex/trajectory, /pegflex/trajectory_path and /pegflex/markers."""
        while self._planned:
            traj, msg, stamp, thickness = self._planned.popleft()
            self._trajectory_pub.publish(msg)
            self._path_pub.publish(path_msg(traj, stamp, self._frame, self._geometry.hole_y))
            self._markers_pub.publish(markers_msg(traj, self._geometry, stamp, thickness,
                                                  self._frame))


def main(args=None) -> int:
    """Run trajectory_node until shutdown (exit 2: a start-up parameter refused)."""
    return run_node(TrajectoryNode, args=args)


if __name__ == '__main__':
    main()
