# SPDX-License-Identifier: Apache-2.0
"""
The density_server executable: one OpenBLAS thread, then :func:`density_server.main`.

A query's products are small (one vector against the active kernels) and run in the executor's
thread; OpenBLAS's worker threads would only compete with the DDS threads for the cores (on a
loaded 2-core machine they made a multi-group query about 2x slower). OpenBLAS reads its thread
count once, when numpy first loads it, so it is set here, before anything imports numpy
(``OPENBLAS_NUM_THREADS``; a value already in the environment wins). A process that embeds
:class:`~pegflex_learning.density_server.DensityServer` (the one-process cell) keeps its own.
"""

import os
from typing import Optional


def main(args: Optional[list] = None) -> int:
    """Run density_server with one BLAS thread (unless the environment says otherwise)."""
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    from .density_server import main as run
    return run(args)
