# SPDX-License-Identifier: Apache-2.0
"""pegflex_sim: the simulated cell (pybullet world, peg chain, arm, gripper, scanner)."""
