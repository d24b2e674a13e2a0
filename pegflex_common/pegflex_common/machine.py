# SPDX-License-Identifier: Apache-2.0
"""The machine a benchmark ran on, as its pages name it (ROS-free; not a node's)."""

from pathlib import Path
import platform


def cpu_model() -> str:
    """Return the CPU's model name (/proc/cpuinfo), else platform's processor or 'unknown'."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'
