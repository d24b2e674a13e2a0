# SPDX-License-Identifier: Apache-2.0
"""
The package graph: every import declared in package.xml, no cycle, the cores free of ROS.

Read from the sources (``ast``), not from a run: a module imported only on one code path counts
as much as one imported at the top. The package of an import is its first dotted part; what the
standard library provides is skipped, the rest must be a dependency of the importing package
(``exec_depend`` / ``depend`` for its runtime code, also ``test_depend`` for its tests and
benchmarks).
"""

import ast
from pathlib import Path
import subprocess
import sys
from typing import Dict, Iterator, Set, Tuple

import pytest

WORKSPACE = Path(__file__).resolve().parents[1]
PACKAGES = {p.parent.name: p.parent for p in WORKSPACE.glob('pegflex_*/package.xml')}
#: import name -> package.xml key, where the two differ
KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'trimesh': 'python3-trimesh-pip',
    'pybullet': 'python3-pybullet-pip', 'pybullet_data': 'python3-pybullet-pip',
    'pytest': 'python3-pytest',
    'catkin_pkg': 'python3-catkin-pkg-modules', 'rclpy': 'rclpy', 'launch': 'launch',
    'launch_ros': 'launch_ros', 'ament_flake8': 'ament_flake8', 'ament_pep257': 'ament_pep257',
}
#: imports whose PyPI package rosdistro has no key for: their keys are defined by the
#: workspace's own rosdep source (tools/rosdep.yaml, added to rosdep by the README's ROS path)
KEYS.update({'mcap': 'python3-mcap-pip', 'zstandard': 'python3-zstandard-pip',
             'rosbags': 'python3-rosbags-pip', 'dask': 'python3-dask-pip',
             'distributed': 'python3-distributed-pip', 'ngsolve': 'python3-ngsolve-pip',
             'netgen': 'python3-ngsolve-pip', 'manifold3d': 'python3-manifold3d-pip'})
OWN_ROSDEP = WORKSPACE / 'tools' / 'rosdep.yaml'
#: modules of the test tree itself (conftest and helpers next to the tests)
LOCAL = {'conftest'}
ROSDEP_KEYS = WORKSPACE / 'test' / 'rosdep_keys.txt'


def _depends(package: str) -> Tuple[Set[str], Set[str]]:
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(PACKAGES[package] / 'package.xml'))
    run = {d.name for d in pkg.exec_depends + pkg.build_export_depends + pkg.build_depends}
    return run, run | {d.name for d in pkg.test_depends}


def _imports(path: Path) -> Iterator[Tuple[str, int]]:
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split('.')[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split('.')[0], node.lineno


def _undeclared(package: str) -> Dict[str, str]:
    root = PACKAGES[package]
    run, test = _depends(package)
    # a test's or a benchmark's sibling modules (learning_oracle, bench_scans) are its own
    local = LOCAL | {p.stem for d in ('test', 'benchmarks') for p in (root / d).glob('*.py')}
    missing: Dict[str, str] = {}
    for path in root.rglob('*.py'):
        if path.name == 'setup.py':
            continue
        # tests and benchmarks may use their test_depends too
        in_test = bool({'test', 'benchmarks'} & set(path.relative_to(root).parts))
        for name, line in _imports(path):
            if name in sys.stdlib_module_names or name == package or name in local:
                continue
            key = KEYS.get(name, name)
            if key not in (test if in_test else run):
                missing.setdefault(key, f'{path.relative_to(WORKSPACE)}:{line} imports {name}')
    return missing


@pytest.mark.linter
@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_every_import_is_declared_in_package_xml(package):
    missing = _undeclared(package)
    assert not missing, (f'{package}/package.xml does not declare ' + ', '.join(sorted(missing))
                         + ':\n' + '\n'.join(missing.values()))


def _graph() -> Dict[str, Set[str]]:
    return {name: _depends(name)[1] & set(PACKAGES) for name in PACKAGES}


@pytest.mark.linter
def test_the_package_graph_has_no_cycle():
    graph, order, state = _graph(), [], {}

    def visit(name, path):
        if state.get(name) == 'done':
            return
        assert state.get(name) != 'open', 'dependency cycle: ' + ' -> '.join(path + [name])
        state[name] = 'open'
        for dep in sorted(graph[name]):
            visit(dep, path + [name])
        state[name] = 'done'
        order.append(name)
    for name in sorted(graph):
        visit(name, [])
    # colcon agrees (it orders the build by the same package.xml files)
    run = subprocess.run([sys.executable, '-m', 'colcon', 'list', '--topological-order',
                          '--names-only', '--base-paths', str(WORKSPACE)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    listed = run.stdout.split()
    assert set(listed) == set(PACKAGES)
    for name in listed:
        assert all(listed.index(dep) < listed.index(name) for dep in graph[name]), name


@pytest.mark.linter
def test_bringup_is_on_top_and_common_at_the_bottom():
    graph = _graph()
    assert not [n for n, deps in graph.items() if 'pegflex_bringup' in deps]
    assert graph['pegflex_common'] == set()
    assert 'pegflex_common' in graph['pegflex_model']


#: Modules that must import without rclpy (the ROS-free cores and the whole lab).
ROS_FREE = (['pegflex_common.cell_geometry']
            + [f'pegflex_model.{m}' for m in ('beam', 'catalogue', 'features', 'geometry',
                                              'material', 'nurbs', 'pipeline', 'section',
                                              'study', 'validate')]
            + [f'pegflex_learning.{m}' for m in ('density', 'live', 'sparse', 'store',
                                                 'shipped')]
            + ['pegflex_executor.trajectory', 'pegflex_executor.panda']
            + [f'pegflex_sim.{m}' for m in ('arm', 'cell', 'chain', 'clearance', 'evaluate',
                                            'objects', 'scanner', 'world')]
            + sorted(f'pegflex_lab.{p.stem}'
                     for p in (WORKSPACE / 'pegflex_lab' / 'pegflex_lab').glob('*.py')
                     if p.stem != '__init__'))


@pytest.mark.linter
def test_the_cores_and_the_lab_import_without_ros():
    code = ('import importlib, sys\n'
            "for name in ('rclpy', 'rosidl_runtime_py', 'launch', 'launch_ros'):\n"
            '    sys.modules[name] = None  # an import of it raises ImportError\n'
            'for module in sys.argv[1:]:\n'
            '    importlib.import_module(module)\n')
    run = subprocess.run([sys.executable, '-c', code, *ROS_FREE], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]


def _pinned_keys() -> Set[str]:
    return {line.strip() for line in ROSDEP_KEYS.read_text().splitlines()
            if line.strip() and not line.startswith('#')}


def _own_keys() -> Dict[str, list]:
    import yaml
    rules = yaml.safe_load(OWN_ROSDEP.read_text())
    return {key: rule['ubuntu']['pip']['packages'] for key, rule in rules.items()}


@pytest.mark.linter
@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_every_package_xml_key_is_a_known_rosdep_key(package):
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(PACKAGES[package] / 'package.xml'))
    keys = {d.name for d in pkg.build_depends + pkg.buildtool_depends + pkg.exec_depends
            + pkg.build_export_depends + pkg.test_depends + pkg.doc_depends}
    unknown = sorted(keys - _pinned_keys() - set(_own_keys()) - set(PACKAGES))
    assert not unknown, (f'{package}/package.xml uses {unknown}, neither in '
                         f'{ROSDEP_KEYS.name} (rosdistro) nor in tools/rosdep.yaml (rosdep '
                         'install would stop on a key it cannot locate)')


@pytest.mark.linter
def test_the_own_rosdep_keys_are_pinned_in_the_lock_and_not_in_rosdistro():
    requirements = (WORKSPACE / 'requirements.txt').read_text()
    own = _own_keys()
    assert not set(own) & _pinned_keys()  # a key rosdistro has is taken from rosdistro
    for key, packages in own.items():
        for name in packages:
            assert f'\n{name}==' in requirements, (key, name)
    readme = (WORKSPACE / 'README.md').read_text()
    section = readme.split('## ROS install path', 1)[1].split('\n## ', 1)[0]
    assert 'tools/rosdep.yaml' in section and 'PIP_CONSTRAINT' in section
