# SPDX-License-Identifier: Apache-2.0
"""
The cell's layout, shared by ``cell.launch.py`` and the tools that start the cell's processes.

``NODES`` are the cell's nodes, one process each in the launch (the one-process ``cell``
composes the same nodes, pegflex_bringup.cell_node.COMPONENTS).

The scanner publishes no scan until each node of its ``wait_for_nodes`` has a subscription on
/pegflex/scan: the nodes of the cell that read the scans (cell.yaml), and the recorder when the
cell records (:func:`scan_readers`), so a cold start never publishes an object before the cell
(or the bag) listens.
"""

from typing import List, Tuple

import yaml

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


def scan_readers(record: bool) -> List[str]:
    """
    Return the nodes the scanner waits for, and the recorder when recording.

    The cell's nodes that read the scans are the scanner's ``wait_for_nodes`` in cell.yaml
    (deformation_node models every scan, the coordinator queues it): the one place they are
    named, for ``ros2 run ... --params-file cell.yaml`` as for both layouts.
    """
    from pegflex_bringup.store import share_file
    with open(share_file('config', 'cell.yaml')) as f:
        config = yaml.safe_load(f)
    readers = list(config['scanner']['ros__parameters']['wait_for_nodes'])
    return readers + (['recorder'] if record and 'recorder' not in readers else [])
