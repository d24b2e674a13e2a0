# SPDX-License-Identifier: Apache-2.0
"""The machine a benchmark ran on, as its pages name it (ROS-free; not a node's)."""

from pathlib import Path
import platform
from typing import Optional


def cpu_model() -> str:
    """Return the CPU's model name (/proc/cpuinfo), else platform's processor or 'unknown'."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def commit(where: str) -> str:
    """Return the short commit of the git checkout holding ``where``, else 'unknown'."""
    import subprocess
    try:
        return subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], check=True, text=True,
                              capture_output=True, cwd=where).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def run_to_page(run, page: Optional[str], title: str, script: str) -> int:
    """
    Run ``run()`` with its stdout also captured, then write it as a Markdown page; return its code.

    ``script``: the benchmark's own file (``__file__``). The page says its command as typed at
    the workspace root (``python <script relative to the checkout> <this process's
    arguments>``) and the checkout's commit above the output, so a figure on it is regenerated
    by running that command: the commit as the run started (the code it imported), not as it
    ended (a commit made during a long run named the later one). Without a ``page`` (None or
    empty) ``run()`` just runs.
    """
    if not page:
        return run()
    import contextlib
    import io
    import os
    import sys
    out = io.StringIO()
    where = os.path.dirname(os.path.abspath(script))
    revision = commit(where)

    class Tee(io.TextIOBase):
        def write(self, text):
            sys.__stdout__.write(text)
            sys.__stdout__.flush()
            return out.write(text)
    with contextlib.redirect_stdout(Tee()):
        code = run()
    command = 'python ' + ' '.join([os.path.relpath(os.path.abspath(script), _toplevel(where))]
                                   + sys.argv[1:])
    os.makedirs(os.path.dirname(os.path.abspath(page)), exist_ok=True)
    with open(page, 'w') as f:
        f.write(f'# {title}\n\nCommand (workspace root, after `source install/setup.bash`, '
                f'commit {revision}): `{command}`\n\n```\n{out.getvalue()}```\n')
    return code


def _toplevel(where: str) -> str:
    """Return the root of the git checkout holding ``where``, else the working directory."""
    import os
    import subprocess
    try:
        return subprocess.run(['git', 'rev-parse', '--show-toplevel'], check=True, text=True,
                              capture_output=True, cwd=where).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return os.getcwd()
