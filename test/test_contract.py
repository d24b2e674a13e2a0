# SPDX-License-Identifier: Apache-2.0
"""Every message, service, action and field of the public contract (shared DESIGN.md) exists."""

import importlib

import pytest

MESSAGES = {
    'Material': 'density youngs_modulus poisson_ratio',
    'ScannedObject': 'header object_id mesh material grasp_depth',
    'NurbsSurface': 'degree_u degree_v knots_u knots_v count_u count_v control_points weights',
    'DeformationModel': 'header object_id beam_model length free_length thickness width '
                        'slenderness pitch tip_deflection tip_angle centerline_x centerline_z '
                        'undeformed deformed material',
    'ObjectFeatures': 'header object_id values grid_u grid_v length',
    'ControlPoint': 'x z pitch',
    'PlanarPose': 'x z pitch',
    'InsertionTrajectory': 'header object_id start end control_point poses time_from_start',
    'InsertionOutcome': 'header object_id success min_clearance failure_reason control_point '
                        'features',
    'CellStatus': 'header object_id stage message',
}
SERVICES = {
    'ComputeDeformation': ('object pitch', 'success message error_code model'),
    'ExtractFeatures': ('model', 'success message error_code features'),
    'GetControlPoint': ('features', 'success message error_code control_point density '
                                    'expected_clearance particles'),
    'AddExperience': ('object_id features control_point success min_clearance source',
                      'accepted message error_code particles'),
    'PlanInsertion': ('model control_point', 'success message error_code trajectory'),
    'GraspObject': ('object model', 'success message error_code'),
}
ACTION = ('trajectory model', 'success min_clearance message', 'progress clearance')


def _fields(cls) -> set:
    return set(cls.get_fields_and_field_types())


@pytest.mark.parametrize('name', sorted(MESSAGES))
def test_message_fields(name):
    cls = getattr(importlib.import_module('pegflex_msgs.msg'), name)
    missing = set(MESSAGES[name].split()) - _fields(cls)
    assert not missing, f'{name} lacks {missing}'


@pytest.mark.parametrize('name', sorted(SERVICES))
def test_service_fields(name):
    srv = getattr(importlib.import_module('pegflex_msgs.srv'), name)
    request, response = SERVICES[name]
    assert not set(request.split()) - _fields(srv.Request)
    assert not set(response.split()) - _fields(srv.Response)
    assert srv.Response.NONE == 0


def test_action_fields():
    from pegflex_msgs.action import ExecuteInsertion
    goal, result, feedback = ACTION
    assert not set(goal.split()) - _fields(ExecuteInsertion.Goal)
    assert not set(result.split()) - _fields(ExecuteInsertion.Result)
    assert not set(feedback.split()) - _fields(ExecuteInsertion.Feedback)


def test_types_of_key_fields():
    from pegflex_msgs.msg import DeformationModel, InsertionTrajectory, ScannedObject
    assert ScannedObject.get_fields_and_field_types()['mesh'] == 'shape_msgs/Mesh'
    assert DeformationModel.get_fields_and_field_types()['centerline_x'] == 'sequence<double>'
    assert InsertionTrajectory.get_fields_and_field_types()['time_from_start'] == \
        'sequence<builtin_interfaces/Duration>'
    assert InsertionTrajectory.get_fields_and_field_types()['poses'] == \
        'sequence<pegflex_msgs/PlanarPose>'
