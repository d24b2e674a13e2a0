# SPDX-License-Identifier: Apache-2.0
"""This package's own linters (flake8, pep257, SPDX header): `colcon test` runs them alone."""

from pegflex_common.lint import package_linters
import pytest

pytestmark = pytest.mark.linter
test_flake8, test_pep257, test_spdx_licence_header = package_linters(__file__)
