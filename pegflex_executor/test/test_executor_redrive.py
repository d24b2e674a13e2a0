# SPDX-License-Identifier: Apache-2.0
"""Re-drive: the field-by-field comparison, and the bags of bags/ against live model nodes."""

import copy
import math
from pathlib import Path

from geometry_msgs.msg import Point
from pegflex_executor.redrive import compare_messages, compare_topic, format_report, Tolerance
from pegflex_msgs.msg import DeformationModel, ObjectFeatures
import pytest

BAGS = Path(__file__).resolve().parents[2] / 'bags'


def features(object_id='strip_40-0001', values=(0.1, 0.2, 0.3)) -> ObjectFeatures:
    msg = ObjectFeatures(object_id=object_id, values=list(values), grid_u=3, grid_v=1,
                         length=0.0332)
    msg.header.frame_id = 'gripper'
    msg.header.stamp.sec = 12
    return msg


def test_equal_within_tolerance_and_stamps_ignored():
    a = features()
    b = features(values=(0.1, 0.2 * (1 + 1e-9), 0.3))
    b.header.stamp.sec = 99
    assert compare_messages(a, b) == []
    b.header.frame_id = 'cell'
    assert [d.path for d in compare_messages(a, b)] == ['header.frame_id']


def test_largest_difference_of_an_array_and_nested_paths():
    a = features(values=(0.1, 0.2, 0.3, 0.4))
    b = features(values=(0.1, 0.25, 0.3, 0.1))
    (diff,) = compare_messages(a, b, Tolerance(relative=1e-3))
    assert (diff.path, diff.index, diff.count) == ('values', 3, 2)
    assert math.isclose(diff.difference, 0.3)
    m = DeformationModel(object_id='x', beam_model='elastica')
    m.deformed.control_points = [Point(x=1.0, z=-0.01), Point(x=2.0)]
    n = copy.deepcopy(m)
    n.deformed.control_points[0].z = -0.02
    n.beam_model = 'euler_bernoulli'
    assert sorted(d.path for d in compare_messages(m, n)) == \
        ['beam_model', 'deformed.control_points[0].z']


def test_topic_report_pairs_by_object_id_and_names_missing():
    recorded = [features('a'), features('b'), features('c')]
    live = [features('c'), features('a', values=(0.1, 0.2)), features('z')]
    report = compare_topic('/pegflex/features', recorded, live)
    assert (report.matched, report.equal, report.missing, report.extra) == (2, 1, ['b'], ['z'])
    assert list(report.differing) == ['a'] and not report.ok
    text = format_report([report])
    assert 'values: 1 message(s); a: values: length recorded 3, live 2' in text
    assert 'missing (no live output): b' in text
    assert text.endswith('redrive: MISMATCH on /pegflex/features')
    assert format_report([compare_topic('/t', recorded, recorded)]).endswith(
        'redrive: OK, 3 messages equal on 1 topic(s)')


@pytest.fixture
def model_nodes(spawn, ros_exe):
    def start(deformation_args=(), feature_args=()):
        procs = [spawn(ros_exe('pegflex_model', 'deformation_node'), '--ros-args',
                       *deformation_args),
                 spawn(ros_exe('pegflex_model', 'feature_node'), '--ros-args', *feature_args)]
        for proc in procs:
            proc.wait_for_output('ready')
        return procs
    return start


def run_redrive(spawn, ros_exe, *args):
    proc = spawn(ros_exe('pegflex_executor', 'redrive'), *args)
    rc = proc.popen.wait(60)
    return rc, proc.output()


@pytest.mark.dds
def test_redrive_bags_against_live_nodes_match(model_nodes, spawn, ros_exe):
    model_nodes()
    for name in ('paper_strips.mcap', 'unseen_strips.mcap'):
        rc, out = run_redrive(spawn, ros_exe, BAGS / name, '--timeout', '15')
        assert rc == 0, out
        assert '/pegflex/deformation: 3 recorded, 3 matched, 3 equal, 0 differing' in out, out
        assert '/pegflex/features: 3 recorded, 3 matched, 3 equal, 0 differing' in out, out
        assert 'redrive: OK, 6 messages equal on 2 topic(s)' in out


@pytest.mark.dds
def test_redrive_names_the_differing_fields(model_nodes, spawn, ros_exe):
    model_nodes(['-p', 'model:=euler_bernoulli'], ['-p', 'grid_u:=7'])
    rc, out = run_redrive(spawn, ros_exe, BAGS / 'paper_strips.mcap', '--timeout', '15')
    assert rc == 1, out
    assert '/pegflex/deformation: 3 recorded, 3 matched, 0 equal, 3 differing' in out, out
    assert 'beam_model: 3 message(s)' in out and "live 'euler_bernoulli'" in out, out
    assert 'tip_deflection: 3 message(s)' in out, out
    assert 'grid_u: 3 message(s)' in out and 'recorded 5, live 7' in out, out
    assert 'redrive: MISMATCH on /pegflex/deformation, /pegflex/features' in out


@pytest.mark.dds
def test_redrive_reports_missing_outputs_and_bad_bags(model_nodes, spawn, ros_exe, tmp_path):
    model_nodes()
    rc, out = run_redrive(spawn, ros_exe, BAGS / 'paper_strips.mcap', '--timeout', '5',
                          '--compare', '/pegflex/features', '/pegflex/outcome')
    assert rc == 1, out
    assert '/pegflex/features: 3 recorded, 3 matched, 3 equal' in out, out
    assert 'missing (no live output): strip_40-0001, strip_60-0002, strip_80-0003' in out
    (tmp_path / 'junk.mcap').write_bytes(b'not a bag')
    rc, out = run_redrive(spawn, ros_exe, tmp_path / 'junk.mcap')
    assert rc == 2 and 'is not an MCAP file' in out, out
    rc, out = run_redrive(spawn, ros_exe, BAGS / 'paper_strips.mcap', '--topics-in', '/nope')
    assert rc == 2 and 'has no messages on /nope' in out, out
