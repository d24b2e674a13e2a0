# SPDX-License-Identifier: Apache-2.0
"""
The linters every pegflex package runs on itself: flake8 and pep257 (ament's), the SPDX header.

Each package's ``test/test_<pkg>_lint.py`` is two lines over :func:`package_linters`, so
``colcon test --packages-select X`` (or pytest on one package) lints that package; the
workspace's ``test/test_lint.py`` lints what lies outside the packages (test/, tools/).
"""

from pathlib import Path
import subprocess
import sys
from typing import Callable, Iterable, Iterator, List, Sequence, Tuple

SPDX = 'SPDX-License-Identifier: Apache-2.0'
LICENSED = ('*.py', 'CMakeLists.txt', 'Makefile', 'ros2run', 'run')
SKIP = {'build', 'install', 'log', '.venv', '.git', '__pycache__'}


def flake8_errors(paths: Sequence[Path]) -> str:
    """Return ament_flake8's errors for ``paths`` ('' when clean)."""
    # In a process of its own: flake8 forks its workers, and a fork of a test process whose
    # earlier tests started DDS threads can deadlock in a lock one of those threads held.
    code = ('import sys; from ament_flake8.main import main_with_errors; '
            "rc, errors = main_with_errors(argv=sys.argv[1:]); print('\\n'.join(errors)); "
            'sys.exit(rc)')
    run = subprocess.run([sys.executable, '-c', code, *[str(p) for p in paths]],
                         capture_output=True, text=True, timeout=240)
    return '' if run.returncode == 0 else f'{run.stdout[-8000:]}{run.stderr[-2000:]}'


def pep257_errors(paths: Sequence[Path]) -> str:
    """Return ament_pep257's report for ``paths`` ('' when clean)."""
    run = subprocess.run([sys.executable, '-m', 'ament_pep257.main', *[str(p) for p in paths]],
                         capture_output=True, text=True, timeout=240)
    return '' if run.returncode == 0 else f'{run.stdout[-8000:]}{run.stderr[-2000:]}'


def licensed_files(roots: Iterable[Path]) -> Iterator[Path]:
    """Yield the files below ``roots`` that must carry the SPDX header."""
    for root in roots:
        candidates = [root] if root.is_file() else \
            [p for pattern in LICENSED for p in root.rglob(pattern)]
        for path in candidates:
            if not set(path.parts) & SKIP:
                yield path


def unlicensed(roots: Iterable[Path]) -> List[str]:
    """Return the files of ``roots`` without the SPDX header in their first 3 lines."""
    return [str(p) for p in licensed_files(roots)
            if SPDX not in ''.join(p.read_text().splitlines(True)[:3])]


def package_linters(test_file: str) -> Tuple[Callable[[], None], ...]:
    """Return (test_flake8, test_pep257, test_spdx_licence_header) for the package of a test."""
    package = Path(test_file).resolve().parents[1]

    def test_flake8() -> None:
        errors = flake8_errors([package])
        assert not errors, f'flake8 errors in {package.name}:\n{errors}'

    def test_pep257() -> None:
        errors = pep257_errors([package])
        assert not errors, f'pep257 errors in {package.name}:\n{errors}'

    def test_spdx_licence_header() -> None:
        assert list(licensed_files([package])), f'no licensed file found in {package}'
        missing = unlicensed([package])
        assert not missing, f'files without "{SPDX}" in their first 3 lines: {missing}'
    return test_flake8, test_pep257, test_spdx_licence_header
