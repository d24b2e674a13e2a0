# SPDX-License-Identifier: Apache-2.0
"""
The launch arguments of ``cell.launch.py``, checked all at once before any node starts.

ROS-free and launch-free (plain strings in, plain values out), so the rule is tested on every
install, and the launch file refuses a bad value before it returns a single node action: a
refused launch starts nothing, so nothing is left running. Every problem is named in one
message (argument, value, what is allowed), not only the first.
"""

from dataclasses import dataclass
import os
from typing import Dict, List, Mapping, Tuple

#: name -> (default, description) of every argument the launch file declares
ARGUMENTS: Dict[str, Tuple[str, str]] = {
    'objects': ('', 'scanner queue: catalogue names or mesh files, e.g. '
                    "\"['strip_40','strip_80']\"; '' = config/cell.yaml's"),
    'store_path': ('', "experience store; '' = the shipped dataset"),
    'dataset': ('', 'npz/CSV dataset imported when store_path is empty; '
                    "'' = pegflex_learning's data/paper_strips.npz"),
    'record': ('false', 'also record the cell to MCAP: true or false'),
}

#: what launch's IfCondition takes as a boolean (case-insensitive)
TRUE_WORDS = ('true', '1')
FALSE_WORDS = ('false', '0')
MESH_SUFFIXES = ('.stl', '.obj', '.ply')


class LaunchArgumentError(ValueError):
    """One or more launch arguments are not allowed; the message names each one."""


@dataclass(frozen=True)
class CellArguments:
    """The checked values: the scanner's objects ([] = the YAML's), paths, record."""

    objects: List[str]
    store_path: str
    dataset: str
    record: bool


def _bool(value: str) -> bool:
    word = value.strip().lower()
    if word in TRUE_WORDS:
        return True
    if word in FALSE_WORDS:
        return False
    raise ValueError('expected true or false')


def _objects(value: str) -> List[str]:
    """Parse "['a','b']", '[a, b]', 'a,b' or 'a'; check every entry names an object."""
    from pegflex_model.catalogue import CATALOGUE
    text = value.strip()
    if not text:
        return []
    if text.startswith('[') != text.endswith(']'):
        raise ValueError("expected a list such as \"['strip_40','strip_80']\"")
    names = [n.strip().strip('\'"').strip() for n in text.strip('[]').split(',')]
    if not all(names):
        raise ValueError("an empty name in the list; expected \"['strip_40','strip_80']\"")
    for name in names:
        if name in CATALOGUE or name.startswith(('train_', 'held_')):
            continue  # a catalogue name; a study name is resolved by the scanner
        if name.lower().endswith(MESH_SUFFIXES):
            if not os.path.isfile(name):
                raise ValueError(f'mesh file {name!r} does not exist')
            continue
        raise ValueError(f'{name!r} is not a catalogue name ({", ".join(sorted(CATALOGUE))}), '
                         'a study object (train_NN_*, held_NN_*) or a mesh file '
                         f'({"/".join(MESH_SUFFIXES)})')
    return names


def _file(value: str, what: str) -> str:
    path = os.path.expanduser(value.strip())
    if path and not os.path.isfile(path):
        raise ValueError(f'{what} {path} does not exist (or is not a file)')
    return path


def check_launch_arguments(values: Mapping[str, str]) -> CellArguments:
    """
    Check every launch argument of the cell; return their values.

    :param values: argument name -> its text (missing ones take their default).
    :raises LaunchArgumentError: naming each refused argument, its value and what is allowed.
    """
    text = {name: str(values.get(name, default)) for name, (default, _) in ARGUMENTS.items()}
    checks = {
        'objects': _objects,
        'store_path': lambda v: _file(v, 'the experience store'),
        'dataset': lambda v: _file(v, 'the dataset'),
        'record': _bool,
    }
    checked, problems = {}, []
    for name, check in checks.items():
        try:
            checked[name] = check(text[name])
        except ValueError as err:
            problems.append(f"launch argument {name}:='{text[name]}' is not allowed: {err}")
    if problems:
        raise LaunchArgumentError('the cell was not started (no node runs): '
                                  + '; '.join(problems))
    return CellArguments(**checked)
