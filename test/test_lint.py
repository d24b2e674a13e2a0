# SPDX-License-Identifier: Apache-2.0
"""
The linters for what lies outside the packages, and every package.xml.

test/, tools/, conftest.py, Makefile and CI; each package lints its own code in its
test/test_<pkg>_lint.py.
"""

from pathlib import Path

from pegflex_common.lint import flake8_errors, pep257_errors, unlicensed
import pytest

WORKSPACE = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent for p in WORKSPACE.glob('pegflex_*/package.xml'))
OUTSIDE = [WORKSPACE / 'test', WORKSPACE / 'tools', WORKSPACE / 'conftest.py']
LICENSED_OUTSIDE = OUTSIDE + [WORKSPACE / 'Makefile', WORKSPACE / '.ci',
                              WORKSPACE / 'pegflex_msgs']


@pytest.mark.linter
def test_flake8():
    errors = flake8_errors(OUTSIDE)
    assert not errors, f'flake8 errors:\n{errors}'


@pytest.mark.linter
def test_pep257():
    errors = pep257_errors(OUTSIDE)
    assert not errors, f'pep257 errors:\n{errors}'


@pytest.mark.linter
def test_spdx_licence_header():
    missing = unlicensed(LICENSED_OUTSIDE)
    assert not missing, f'files without the SPDX header in their first 3 lines: {missing}'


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
