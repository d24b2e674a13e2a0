# SPDX-License-Identifier: Apache-2.0
"""
pegflex_model: scanned mesh -> elastic deformation -> NURBS surfaces -> feature vector.

The core modules (material, section, beam, geometry, nurbs, features, pipeline, catalogue)
never import rclpy; ``conversions`` is the one module that converts messages, and the two node
modules are thin wrappers around :func:`pegflex_model.pipeline.model_mesh` and
:func:`pegflex_model.features.feature_vector`.
"""
