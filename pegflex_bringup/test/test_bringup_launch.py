# SPDX-License-Identifier: Apache-2.0
"""
cell.launch.py fails safe: bad arguments start nothing, a node that dies ends the whole cell.

The argument rule (pegflex_bringup.launch_args) is tested everywhere; the launch itself needs
launch and launch_ros (a ROS install: they are not on PyPI), and runs through ``ros2 launch``
when it is on PATH, else through launch's LaunchService (test/launch_cell.py).
"""

import os
from pathlib import Path
import shutil
import signal
import sys

from conftest import wait_until
from pegflex_bringup.launch_args import check_launch_arguments, LaunchArgumentError
from pegflex_bringup.store import share_file
import pytest

HERE = Path(__file__).resolve().parent


def test_every_argument_is_checked_and_each_bad_one_named(tmp_path):
    with pytest.raises(LaunchArgumentError) as refused:
        check_launch_arguments({'record': 'maybe', 'objects': "['strip_40','strip_99']",
                                'store_path': str(tmp_path / 'nope.sqlite')})
    message = str(refused.value)
    assert "record:='maybe' is not allowed: expected true or false" in message
    assert "objects:='['strip_40','strip_99']' is not allowed: 'strip_99' is not a " \
           'catalogue name' in message
    assert 'strip_40' in message.split("'strip_99' is not a catalogue name")[1]  # the allowed
    assert f"store_path:='{tmp_path / 'nope.sqlite'}' is not allowed: the experience store " \
           in message
    assert 'no node runs' in message
    with pytest.raises(LaunchArgumentError, match="dataset:='.*missing.npz'.*does not exist"):
        check_launch_arguments({'dataset': str(tmp_path / 'missing.npz')})
    with pytest.raises(LaunchArgumentError, match="mesh file '/no/part.stl' does not exist"):
        check_launch_arguments({'objects': '/no/part.stl'})


def test_good_arguments_are_parsed(tmp_path):
    mesh = tmp_path / 'part.stl'
    mesh.write_text('solid x\nendsolid x\n')
    args = check_launch_arguments({'objects': f"['strip_40', \"{mesh}\", train_03_x]",
                                   'record': 'True'})
    assert args.objects == ['strip_40', str(mesh), 'train_03_x']
    assert args.record is True
    defaults = check_launch_arguments({})
    assert defaults.objects == [] and defaults.record is False
    assert defaults.store_path == '' and defaults.dataset == ''
    assert check_launch_arguments({'objects': 'strip_60,strip_80', 'record': '0'}).objects == \
        ['strip_60', 'strip_80']


def _launch_command(*arguments: str):
    # launch.launch_service, not launch: a source tree's launch/ folder imports as a namespace
    pytest.importorskip('launch.launch_service',
                        reason='launch is not installed (a ROS install has it; not on PyPI)')
    pytest.importorskip('launch_ros.actions', reason='launch_ros is not installed')
    if shutil.which('ros2'):
        return ['ros2', 'launch', 'pegflex_bringup', 'cell.launch.py', *arguments]
    return [sys.executable, str(HERE / 'launch_cell.py'), share_file('launch', 'cell.launch.py'),
            *arguments]


def _session(sid: int):
    """Return {pid: command line} of the live processes in session ``sid`` (orphans too)."""
    found = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f'/proc/{entry}/stat').read_text()
            cmdline = Path(f'/proc/{entry}/cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        fields = stat.rsplit(')', 1)[1].split()
        if int(fields[3]) == sid and fields[0] != 'Z':
            found[int(entry)] = cmdline
    return found


def _nodes(sid: int):
    return {pid: cmd for pid, cmd in _session(sid).items() if '/lib/pegflex_' in cmd}


@pytest.mark.dds
def test_a_bad_argument_starts_no_node(spawn):
    launch = spawn(*_launch_command('record:=maybe', 'objects:=strip_40'))
    code = launch.popen.wait(120)
    output = launch.output()
    assert code != 0, output
    assert "record:='maybe' is not allowed: expected true or false" in output
    assert 'process started' not in output
    assert not _session(launch.popen.pid), _session(launch.popen.pid)


@pytest.mark.dds
def test_a_node_that_dies_ends_the_launch_and_leaves_nothing_behind(spawn):
    launch = spawn(*_launch_command("objects:=['strip_40']"))
    sid = launch.popen.pid
    assert wait_until(lambda: len(_nodes(sid)) == 7, 120), (_nodes(sid), launch.output())
    victim = next(pid for pid, cmd in _nodes(sid).items() if 'feature_node' in cmd)
    os.kill(victim, signal.SIGKILL)
    launch.popen.wait(120)
    output = launch.output()
    assert 'feature_node exited (code -9): every node of the cell is required' in output
    assert wait_until(lambda: not _session(sid), 30), (_session(sid), output)
