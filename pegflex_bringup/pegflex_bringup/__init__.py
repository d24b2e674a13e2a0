# SPDX-License-Identifier: Apache-2.0
"""The cell composed: :mod:`.cell_node` (one process), ``launch/cell.launch.py``, :mod:`.store`."""
