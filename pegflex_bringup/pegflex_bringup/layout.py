# SPDX-License-Identifier: Apache-2.0
"""
The cell's layout, shared by ``cell.launch.py`` and the tools that start the cell's processes.

``NODES`` are the cell's nodes, one process each in the launch (the one-process ``cell``
composes the same nodes, pegflex_bringup.cell_node.COMPONENTS).

The scanner publishes no scan until each node named here has a subscription on /pegflex/scan
(its ``wait_for_nodes``): the nodes of the cell that read the scans, and the recorder when the
cell records, so a cold start never publishes an object before the cell (or the bag) listens.
"""

from typing import List, Tuple

#: (package, executable) of every node, servers first and the scanner last
NODES: List[Tuple[str, str]] = [
    ('pegflex_model', 'deformation_node'),
    ('pegflex_model', 'feature_node'),
    ('pegflex_learning', 'density_server'),
    ('pegflex_executor', 'trajectory_node'),
    ('pegflex_sim', 'arm_sim'),
    ('pegflex_executor', 'coordinator'),
    ('pegflex_sim', 'scanner'),
]

#: the cell's nodes that subscribe to /pegflex/scan (deformation_node models every scan, the
#: coordinator queues it)
SCAN_READERS = ('deformation_node', 'coordinator')


def scan_readers(record: bool) -> List[str]:
    """Return the nodes the scanner waits for: SCAN_READERS, and the recorder when recording."""
    return list(SCAN_READERS) + (['recorder'] if record else [])
