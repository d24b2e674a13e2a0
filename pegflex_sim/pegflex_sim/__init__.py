# SPDX-License-Identifier: Apache-2.0
"""pegflex_sim: the pybullet cell and the control-point sweep of Table 1."""
