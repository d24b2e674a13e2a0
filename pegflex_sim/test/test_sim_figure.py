# SPDX-License-Identifier: Apache-2.0
"""The side-view picture of an insertion: its numbers are the judge's, its PNG is readable."""

import re
import subprocess

import numpy as np
from pegflex_common.cell_geometry import load
from pegflex_sim import objects
from pegflex_sim.evaluate import evaluate_fast, poses_for, prepare, SweepSettings
from pegflex_sim.figure import draw
from pegflex_sim.plot_insertion import insertions
import pytest


@pytest.mark.parametrize('name, cp', [('strip_80', (1.311, 0.198, 0.026)),   # the bag's cp
                                      ('strip_60', (0.5, 0.5, 0.5)),         # straight
                                      ('strip_40', (0.2, 1.4, -0.4))])
def test_the_picture_measures_what_the_judge_measures(name, cp, tmp_path):
    g = load()
    obj = objects.resolve(name)
    prepared = prepare(name, objects.model(obj).section, obj.material, g, SweepSettings())
    success, clearance = evaluate_fast(prepared, np.array([cp]))
    poses = poses_for(prepared, np.array([cp]))[0]
    path = tmp_path / f'{name}.png'
    picture = draw(str(path), prepared.chain, poses, prepared.angles_at(poses[:, 2]), g,
                   prepared.target_x, title=name, success=bool(success[0]))
    # the same poses judged the same way: the same minimal clearance (0 on contact)
    assert max(picture.min_clearance, 0.0) == pytest.approx(float(clearance[0]), abs=1e-9)
    assert picture.closest_pose <= picture.at_depth
    if success[0]:
        assert picture.tip[picture.at_depth, 0] >= prepared.target_x
        # the joined points lie the judged clearance apart (unless the closest is beside)
        gap = float(np.linalg.norm(picture.points[0] - picture.points[1]))
        assert picture.beside or gap == pytest.approx(picture.min_clearance, abs=2e-4)
    from matplotlib.image import imread
    height, width = imread(str(path)).shape[:2]
    assert width >= 1500 and height >= 800


def test_plot_insertion_draws_every_object_of_a_recorded_bag(ros_exe, tmp_path):
    proc = subprocess.run([ros_exe('pegflex_sim', 'plot_insertion'), 'bags/paper_strips.mcap',
                           '--out', str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    drawn = dict(re.findall(r'/([^/]+)\.png: minimal clearance ([\d.]+) mm', proc.stdout))
    assert set(drawn) == {'strip_40-0001', 'strip_60-0002', 'strip_80-0003'}
    recorded = insertions('bags/paper_strips.mcap')
    for object_id, clearance in drawn.items():
        assert (tmp_path / f'{object_id}.png').stat().st_size > 20_000
        # the cell's own clearance within 0.1 mm: the picture judges the recorded poses on the
        # kinematic pitch table, the cell judged them live
        reported = 1e3 * recorded[object_id]['outcome'].min_clearance
        assert float(clearance) == pytest.approx(reported, abs=0.1)
    missing = subprocess.run([ros_exe('pegflex_sim', 'plot_insertion'), str(tmp_path / 'no'),
                              '--out', str(tmp_path)], capture_output=True, text=True,
                             timeout=60)
    assert missing.returncode == 2 and 'cannot read' in missing.stderr
    other = subprocess.run([ros_exe('pegflex_sim', 'plot_insertion'), 'bags/paper_strips.mcap',
                            '--out', str(tmp_path), '--object', 'strip_99-0001'],
                           capture_output=True, text=True, timeout=60)
    assert other.returncode == 2 and 'strip_99-0001' in other.stderr


def _leaves(tree):
    if isinstance(tree, str):
        return [tree]
    return _leaves(tree['first']) + _leaves(tree['second'])


def test_the_foxglove_layout_shows_topics_and_fields_the_cell_records():
    import inspect
    import json

    from pegflex_executor.bag import read_bag
    from pegflex_msgs.action import ExecuteInsertion
    from pegflex_sim import arm_sim_node
    with open('bags/pegflex.foxglove.json') as f:
        layout = json.load(f)
    config = layout['configById']
    assert sorted(_leaves(layout['layout'])) == sorted(config)
    recorded = read_bag('bags/paper_strips.mcap').topics()
    scene = config['3D!pegflex']
    assert scene['followTf'] == 'cell'
    for topic in scene['topics']:
        assert topic in recorded
    assert config['RawMessages!pegflex']['topicPath'] in recorded
    fields = ExecuteInsertion.Feedback.get_fields_and_field_types()
    for path in config['Plot!pegflex']['paths']:
        topic, _, field = path['value'].partition('.')
        assert topic in recorded
        assert field.startswith('feedback.') and field.split('.', 1)[1] in fields
    # the camera is not in the shipped bags (recorded without it): arm_sim publishes it
    camera = config['Image!pegflex']['imageMode']['imageTopic']
    assert f"'{camera}'" in inspect.getsource(arm_sim_node)
