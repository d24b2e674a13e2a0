# SPDX-License-Identifier: Apache-2.0
"""
pegflex_lab: the experiments around the cell, ROS-free (no rclpy, no node).

The exhaustive control-point sweep (:mod:`.sweep`, Table 1), the stand-ins of the real cell
(:mod:`.standin`; the independent FEM truth :mod:`.fem_truth`), the paper's experiments
(:mod:`.experiments`), the evaluation of learned against feature-blind control points
(:mod:`.evaluation`), the study (:mod:`.study_run`) and the paper report (:mod:`.paper_report`,
:mod:`.report`). It uses the simulator's batch evaluation (pegflex_sim.evaluate), never its nodes.
"""
