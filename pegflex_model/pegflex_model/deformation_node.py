# SPDX-License-Identifier: Apache-2.0
"""deformation_node: ScannedObject -> DeformationModel, on /pegflex/scan and as a service."""

import math
from typing import Optional, Tuple

import numpy as np
from pegflex_common.executor import run_node, validate_start_parameters
from pegflex_common.qos import PIPELINE_QOS, STREAM_QOS
from pegflex_model.beam import SolverError
from pegflex_model.constants import MODELS
from pegflex_model.conversions import (deformation_to_msg, material_from_msg, scan_mesh,
                                       support_from_msg, warm_up_scan)
from pegflex_model.geometry import GraspError, MeshError, SizeBounds
from pegflex_model.pipeline import model_mesh, NurbsOptions
from pegflex_msgs.msg import DeformationModel, ScannedObject
from pegflex_msgs.srv import ComputeDeformation
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.node import Node
from rclpy.time import Time

Codes = ComputeDeformation.Response


class DeformationNode(Node):
    """Model the sag of every scanned object; serve /pegflex/compute_deformation."""

    def __init__(self, **kwargs) -> None:
        super().__init__('deformation_node', **kwargs)

        def integer(name, value, low, high, text):
            self.declare_parameter(name, value, ParameterDescriptor(
                description=text, integer_range=[IntegerRange(from_value=low, to_value=high,
                                                              step=1)]))
        self.declare_parameter('model', 'auto', ParameterDescriptor(
            description='beam model: auto | ' + ' | '.join(MODELS)))
        integer('nurbs_degree_u', 3, 1, 5, 'NURBS degree along the object')
        integer('nurbs_degree_v', 2, 1, 5, 'NURBS degree across the object')
        integer('nurbs_count_u', 8, 2, 64, 'NURBS control points along the object')
        integer('nurbs_count_v', 4, 2, 64, 'NURBS control points across the object')
        integer('centerline_samples', 51, 2, 10000, 'samples of the published centerline')
        integer('section_samples', 41, 4, 2000, 'cross-sections cut along the free length')
        self.declare_parameter('default_pitch', 0.0, ParameterDescriptor(
            description='[rad] gripper pitch for objects arriving on /pegflex/scan',
            floating_point_range=[FloatingPointRange(from_value=-math.pi / 2,
                                                     to_value=math.pi / 2)]))
        for name, value, text in (
                ('min_length', SizeBounds.min_length, '[m] shortest object the cell holds; '
                 'shorter scans are refused (a unit error, mostly)'),
                ('max_length', SizeBounds.max_length, '[m] longest object the cell holds; '
                 'longer scans are refused, naming the likely unit')):
            self.declare_parameter(name, value, ParameterDescriptor(
                description=text, floating_point_range=[FloatingPointRange(
                    from_value=1e-4, to_value=10.0)]))
        self.declare_parameter('min_fill', SizeBounds.min_fill, ParameterDescriptor(
            description='[-] a part filling less of its bounding box is refused (not strip-like: '
                        'L-shaped, branched, bent)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.99)]))
        validate_start_parameters(self, self._validate_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self._publisher = self.create_publisher(DeformationModel, '/pegflex/deformation',
                                                PIPELINE_QOS)
        self.warm_up_model = self._warm_up()
        self._subscription = self.create_subscription(ScannedObject, '/pegflex/scan',
                                                      self._on_scan, STREAM_QOS)
        self._service = self.create_service(ComputeDeformation, '/pegflex/compute_deformation',
                                            self._on_compute)
        self.get_logger().info('parameters: ' + ', '.join(
            f'{name}={self.get_parameter(name).value}' for name in sorted(self._parameters)))
        self.get_logger().info('deformation_node ready')

    def _warm_up(self) -> Optional[DeformationModel]:
        """Model warm_up_scan() once (not published), before the subscription exists."""
        started = self.get_clock().now()
        code, text, msg = self._model(warm_up_scan(), 0.0, '')
        took = (self.get_clock().now() - started).nanoseconds / 1e6
        if msg is None:
            self.get_logger().warning(f'warm-up not modelled ({text}); the first scan will '
                                      'be slower')
        else:
            self.get_logger().info(f'warmed up in {took:.0f} ms ({msg.object_id})')
        return msg

    def _validate_parameters(self, parameters) -> SetParametersResult:
        values = {p.name: p.value for p in parameters}
        if 'model' in values and values['model'] not in MODELS + ('auto',):
            return SetParametersResult(successful=False, reason=f'unknown model '
                                       f'{values["model"]!r}; expected auto or {MODELS}')
        names = ('nurbs_degree_u', 'nurbs_degree_v', 'nurbs_count_u', 'nurbs_count_v')
        if any(n in values for n in names) and all(self.has_parameter(n) for n in names):
            merged = [values.get(n, self.get_parameter(n).value) for n in names]
            try:
                NurbsOptions(*merged)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if any(n in values for n in ('min_length', 'max_length')) and \
                all(self.has_parameter(n) for n in ('min_length', 'max_length')):
            try:
                SizeBounds(*[values.get(n, self.get_parameter(n).value)
                             for n in ('min_length', 'max_length')])
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _model(self, obj: ScannedObject, pitch: float,
               model: str) -> Tuple[int, str, Optional[DeformationModel]]:
        p = self.get_parameter
        model = model or p('model').value
        if model not in MODELS + ('auto',):
            return Codes.INVALID_ARGUMENT, f'unknown beam model {model!r}; expected one of ' \
                f'auto, {", ".join(MODELS)}', None
        if not math.isfinite(pitch):
            return Codes.INVALID_ARGUMENT, f'pitch must be finite, got {pitch}', None
        try:
            material = material_from_msg(obj.material)
        except ValueError as exc:
            return Codes.INVALID_MATERIAL, str(exc), None
        try:
            vertices, faces = scan_mesh(obj)
        except ValueError as exc:
            return Codes.INVALID_MESH, str(exc), None
        try:
            nurbs = NurbsOptions(p('nurbs_degree_u').value, p('nurbs_degree_v').value,
                                 p('nurbs_count_u').value, p('nurbs_count_v').value)
            result = model_mesh(vertices, faces, material, float(obj.grasp_depth), pitch, model,
                                nurbs, p('centerline_samples').value,
                                p('section_samples').value,
                                bounds=SizeBounds(p('min_length').value, p('max_length').value,
                                                  p('min_fill').value),
                                grasp_end=obj.grasp_end, grasp_point=np.array(
                                    [obj.grasp_point.x, obj.grasp_point.y, obj.grasp_point.z]),
                                support=support_from_msg(obj))
        except MeshError as exc:
            return Codes.INVALID_MESH, str(exc), None
        except GraspError as exc:
            return Codes.INVALID_GRASP, str(exc), None
        except SolverError as exc:
            return Codes.SOLVER_FAILED, str(exc), None
        except ValueError as exc:
            return Codes.INVALID_ARGUMENT, str(exc), None
        msg = deformation_to_msg(result, obj.object_id, self.get_clock().now().to_msg())
        text = (f'{obj.object_id}: {result.solution.model}, tip deflection '
                f'{result.solution.tip_deflection * 1e3:.2f} mm at pitch {pitch:.3f} rad; scan '
                f'{msg.scan_verdict}')
        return Codes.NONE, text, msg

    def _on_compute(self, request: ComputeDeformation.Request,
                    response: ComputeDeformation.Response) -> ComputeDeformation.Response:
        code, text, msg = self._model(request.object, float(request.pitch), request.beam_model)
        response.success, response.error_code, response.message = code == Codes.NONE, code, text
        if msg is not None:
            response.model = msg
        else:
            self.get_logger().warning(f'compute_deformation refused: {text}')
        return response

    def _on_scan(self, obj: ScannedObject) -> None:
        received = self.get_clock().now()
        code, text, msg = self._model(obj, float(self.get_parameter('default_pitch').value), '')
        if msg is None:
            self.get_logger().error(f'scan {obj.object_id!r} not modelled: {text}')
            return
        self._publisher.publish(msg)
        stamped = Time.from_msg(obj.header.stamp, clock_type=received.clock_type)
        if obj.header.stamp.sec or obj.header.stamp.nanosec:
            text += (f' (received {(received - stamped).nanoseconds / 1e6:.0f} ms after its '
                     f'stamp, modelled in '
                     f'{(self.get_clock().now() - received).nanoseconds / 1e6:.0f} ms)')
        if msg.section_method == 'slice':
            self.get_logger().info(text)
        else:  # modelled, but from a scan that is open or noisy: say so
            self.get_logger().warning(text)


def main(args=None) -> int:
    """Run deformation_node until shutdown (exit 2: a start-up parameter refused)."""
    return run_node(DeformationNode, args=args)


if __name__ == '__main__':
    main()
