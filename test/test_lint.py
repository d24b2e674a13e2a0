# SPDX-License-Identifier: Apache-2.0
"""The linters ROS packages run (ament_flake8, ament_pep257), a licence check, package.xml."""

from pathlib import Path
import subprocess
import sys

import pytest

WORKSPACE = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent for p in WORKSPACE.glob('pegflex_*/package.xml'))
PYTHON_TREES = [p for p in PACKAGES if (p / 'setup.py').exists()] + \
    [WORKSPACE / 'test', WORKSPACE / 'tools', WORKSPACE / 'conftest.py']
SPDX = 'SPDX-License-Identifier: Apache-2.0'
LICENSED = ('*.py', 'CMakeLists.txt', 'Makefile', '*.launch.py', 'ros2run', 'run')


@pytest.mark.linter
def test_flake8():
    # In a process of its own: flake8 forks its workers, and a fork of this process, whose
    # earlier tests started DDS threads, can deadlock in a lock one of those threads held.
    code = ('import sys; from ament_flake8.main import main_with_errors; '
            "rc, errors = main_with_errors(argv=sys.argv[1:]); print('\\n'.join(errors)); "
            'sys.exit(rc)')
    run = subprocess.run([sys.executable, '-c', code, *[str(p) for p in PYTHON_TREES]],
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, f'flake8 errors:\n{run.stdout[-8000:]}{run.stderr[-2000:]}'


@pytest.mark.linter
def test_pep257():
    from ament_pep257.main import main
    assert main(argv=[str(p) for p in PYTHON_TREES]) == 0, 'pep257 errors (printed above)'


def _licensed_files():
    skip = ('build', 'install', 'log', '.venv', '.git')
    for pattern in LICENSED:
        for path in WORKSPACE.rglob(pattern):
            if not set(path.relative_to(WORKSPACE).parts) & set(skip):
                yield path


@pytest.mark.linter
def test_spdx_licence_header():
    files = list(_licensed_files())
    assert len(files) > 5
    missing = [str(p.relative_to(WORKSPACE)) for p in files
               if SPDX not in ''.join(p.read_text().splitlines(True)[:3])]
    assert not missing, f'files without "{SPDX}" in their first 3 lines: {missing}'


@pytest.mark.linter
@pytest.mark.parametrize('package', PACKAGES, ids=lambda p: p.name)
def test_package_xml_is_valid(package):
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(package / 'package.xml'))  # raises InvalidPackage when malformed
    pkg.validate()
    assert pkg.name == package.name
    assert pkg.package_format == 3
    assert pkg.licenses == ['Apache-2.0']
    build_type = pkg.get_build_type()
    assert build_type == ('ament_cmake' if (package / 'CMakeLists.txt').exists()
                          else 'ament_python')
