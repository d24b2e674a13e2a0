# SPDX-License-Identifier: Apache-2.0
"""feature_node: DeformationModel -> ObjectFeatures, on /pegflex/deformation and as a service."""

from typing import Optional, Tuple

from pegflex_common.executor import run_node
from pegflex_common.qos import PIPELINE_QOS
from pegflex_model.conversions import features_to_msg, surfaces_from_model_msg, warm_up_model
from pegflex_model.features import MAX_GRID, surface_features
from pegflex_msgs.msg import DeformationModel, ObjectFeatures
from pegflex_msgs.srv import ExtractFeatures
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.node import Node

Codes = ExtractFeatures.Response


class FeatureNode(Node):
    """Turn every deformation model into its feature vector; serve /pegflex/extract_features."""

    def __init__(self, **kwargs) -> None:
        super().__init__('feature_node', **kwargs)
        for name, value, text in (('grid_u', 5, 'feature grid points along the object'),
                                  ('grid_v', 3, 'feature grid points across the object')):
            self.declare_parameter(name, value, ParameterDescriptor(
                description=text,
                integer_range=[IntegerRange(from_value=1, to_value=MAX_GRID, step=1)]))
        self._publisher = self.create_publisher(ObjectFeatures, '/pegflex/features', PIPELINE_QOS)
        # one extraction before the subscription exists: the first real one is then as fast
        # as the rest (pegflex_model.conversions.warm_up_scan)
        started = self.get_clock().now()
        code, text, _ = self._features(warm_up_model(), 0, 0)
        took = (self.get_clock().now() - started).nanoseconds / 1e6
        self.get_logger().info(f'warmed up in {took:.0f} ms' if code == Codes.NONE else
                               f'warm-up failed ({text}); the first model will be slower')
        self._subscription = self.create_subscription(
            DeformationModel, '/pegflex/deformation', self._on_deformation, PIPELINE_QOS)
        self._service = self.create_service(ExtractFeatures, '/pegflex/extract_features',
                                            self._on_extract)
        self.get_logger().info(f'parameters: grid_u={self.get_parameter("grid_u").value}, '
                               f'grid_v={self.get_parameter("grid_v").value}')
        self.get_logger().info('feature_node ready')

    def _features(self, model: DeformationModel, grid_u: int,
                  grid_v: int) -> Tuple[int, str, Optional[ObjectFeatures]]:
        grid_u = grid_u or self.get_parameter('grid_u').value
        grid_v = grid_v or self.get_parameter('grid_v').value
        if not (1 <= grid_u <= MAX_GRID and 1 <= grid_v <= MAX_GRID):
            return Codes.INVALID_ARGUMENT, f'grid_u and grid_v must be in [1, {MAX_GRID}] (0 = ' \
                f'node parameter), got {grid_u} x {grid_v}', None
        try:
            undeformed, deformed, free_length = surfaces_from_model_msg(model)
            values = surface_features(undeformed, deformed, free_length, grid_u, grid_v)
        except ValueError as exc:
            return Codes.INVALID_MODEL, f'invalid deformation model: {exc}', None
        msg = features_to_msg(values, grid_u, grid_v, free_length, model.object_id, model.header)
        return Codes.NONE, f'{model.object_id}: {values.size} features', msg

    def _on_extract(self, request: ExtractFeatures.Request,
                    response: ExtractFeatures.Response) -> ExtractFeatures.Response:
        code, text, msg = self._features(request.model, int(request.grid_u),
                                         int(request.grid_v))
        response.success, response.error_code, response.message = code == Codes.NONE, code, text
        if msg is not None:
            response.features = msg
        else:
            self.get_logger().warning(f'extract_features refused: {text}')
        return response

    def _on_deformation(self, model: DeformationModel) -> None:
        code, text, msg = self._features(model, 0, 0)
        if msg is None:
            self.get_logger().error(f'deformation {model.object_id!r} skipped: {text}')
            return
        self._publisher.publish(msg)


def main(args=None) -> int:
    """Run feature_node until shutdown (exit 2: a start-up parameter refused)."""
    return run_node(FeatureNode, args=args)


if __name__ == '__main__':
    main()
