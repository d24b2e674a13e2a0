# SPDX-License-Identifier: Apache-2.0
"""The density the cell ships: ``data/paper_strips.npz`` of this package (``make dataset``)."""

import os


def dataset_path() -> str:
    """Return the shipped dataset: the exhaustive sweep of the paper's strips, exported."""
    from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
    try:
        base = get_package_share_directory('pegflex_learning')
    except PackageNotFoundError:  # the source tree
        base = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.path.join(base, 'data', 'paper_strips.npz')
