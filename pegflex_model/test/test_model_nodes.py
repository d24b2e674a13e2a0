# SPDX-License-Identifier: Apache-2.0
"""deformation_node and feature_node over real DDS: services, topics, bad input."""

import threading
import time

import numpy as np
from pegflex_model.catalogue import CATALOGUE
from pegflex_model.conversions import mesh_to_msg
from pegflex_msgs.msg import DeformationModel, Material, ObjectFeatures, ScannedObject
from pegflex_msgs.srv import ComputeDeformation, ExtractFeatures
import pytest

Codes = ComputeDeformation.Response


def scanned(name='strip_80', object_id='obj'):
    obj = CATALOGUE[name]
    return ScannedObject(object_id=object_id,
                         mesh=mesh_to_msg(obj.mesh.vertices, obj.mesh.faces),
                         material=Material(density=obj.material.density,
                                           youngs_modulus=obj.material.youngs_modulus,
                                           poisson_ratio=0.0),
                         grasp_depth=obj.grasp_depth)


def bad_scans():
    empty = scanned()
    empty.mesh.vertices, empty.mesh.triangles = [], []
    nan = scanned()
    nan.mesh.vertices[0].x = float('nan')
    inf = scanned()
    inf.mesh.vertices[1].z = float('inf')
    flat = scanned()
    for p in flat.mesh.vertices:
        p.z = 0.0
    density = scanned()
    density.material.density = 0.0
    youngs = scanned()
    youngs.material.youngs_modulus = -3.6e6
    grasp = scanned()
    grasp.grasp_depth = 0.08
    l_part = scanned()  # an L-shaped part: 16 % of its bounding box, no cantilever
    import trimesh
    arm = trimesh.creation.box(extents=(0.06, 0.005, 0.002))
    arm.apply_translation((0.03, 0.0025, 0.0))
    leg = trimesh.creation.box(extents=(0.005, 0.06, 0.002))
    leg.apply_translation((0.0025, 0.03, 0.0))
    shape = trimesh.boolean.union([arm, leg], engine='manifold')
    l_part.mesh = mesh_to_msg(shape.vertices, shape.faces)
    millimetres = scanned()  # saved in mm, as CAD does: an 80 m strip if read as metres
    for p in millimetres.mesh.vertices:
        p.x, p.y, p.z = 1e3 * p.x, 1e3 * p.y, 1e3 * p.z
    return [(empty, '', Codes.INVALID_MESH, 'empty'), (nan, '', Codes.INVALID_MESH, 'NaN'),
            (inf, '', Codes.INVALID_MESH, 'inf'), (flat, '', Codes.INVALID_MESH, 'thickness'),
            (density, '', Codes.INVALID_MATERIAL, 'density'),
            (youngs, '', Codes.INVALID_MATERIAL, 'Young'),
            (grasp, '', Codes.INVALID_GRASP, 'grasp_depth'),
            (millimetres, '', Codes.INVALID_MESH, 'looks like it is in mm (80 mm long'),
            (l_part, '', Codes.INVALID_MESH, 'the part fills 16 % of its bounding box'),
            (scanned(), 'kirchhoff', Codes.INVALID_ARGUMENT, 'unknown beam model')]


@pytest.fixture
def nodes(spawn, ros_exe):
    deformation = spawn(ros_exe('pegflex_model', 'deformation_node'), '--ros-args',
                        '-p', 'centerline_samples:=31', '-p', 'nurbs_count_u:=7')
    features = spawn(ros_exe('pegflex_model', 'feature_node'), '--ros-args',
                     '-p', 'grid_u:=4', '-p', 'grid_v:=2')
    deformation.wait_for_output('deformation_node ready')
    features.wait_for_output('feature_node ready')
    return deformation, features


def test_services_model_strips_and_refuse_bad_input(nodes, ros_client):
    compute = ros_client.node.create_client(ComputeDeformation, '/pegflex/compute_deformation')
    extract = ros_client.node.create_client(ExtractFeatures, '/pegflex/extract_features')
    ok = ros_client.call(compute, ComputeDeformation.Request(object=scanned(), pitch=0.0))
    assert ok.success and ok.error_code == Codes.NONE, ok.message
    model = ok.model
    assert model.beam_model == 'elastica' and model.header.frame_id == 'gripper'
    assert abs(model.tip_deflection - 0.02925) < 1.5e-3
    assert len(model.centerline_x) == 31 and model.undeformed.count_u == 7
    assert len(model.section_s) == len(model.section_area) == len(model.section_inertia) > 2
    assert abs(model.section_inertia[0] - 0.015 * 0.002 ** 3 / 12) < 1e-15
    assert model.material.density == 1150.0 and model.material.poisson_ratio == 0.49
    assert model.length == pytest.approx(0.08) and model.free_length == pytest.approx(0.0732)
    for scan, beam_model, code, text in bad_scans():
        answer = ros_client.call(compute, ComputeDeformation.Request(
            object=scan, pitch=0.0, beam_model=beam_model))
        assert not answer.success and answer.error_code == code, answer.message
        assert text in answer.message
    pitch = ros_client.call(compute, ComputeDeformation.Request(object=scanned(),
                                                                pitch=float('nan')))
    assert not pitch.success and pitch.error_code == Codes.INVALID_ARGUMENT
    again = ros_client.call(compute, ComputeDeformation.Request(
        object=scanned('strip_40'), pitch=0.2, beam_model='euler_bernoulli'))
    assert again.success and again.model.beam_model == 'euler_bernoulli'
    assert again.model.pitch == pytest.approx(0.2)

    features = ros_client.call(extract, ExtractFeatures.Request(model=model))
    assert features.success, features.message
    assert (features.features.grid_u, features.features.grid_v) == (4, 2)
    assert len(features.features.values) == 8 and features.features.length == model.free_length
    assert np.all(np.diff(np.asarray(features.features.values)[::2]) > 0)
    wide = ros_client.call(extract, ExtractFeatures.Request(model=model, grid_u=6, grid_v=3))
    assert wide.success and len(wide.features.values) == 18
    big = ros_client.call(extract, ExtractFeatures.Request(model=model, grid_u=1000))
    assert not big.success and big.error_code == ExtractFeatures.Response.INVALID_ARGUMENT
    empty = ros_client.call(extract, ExtractFeatures.Request(model=DeformationModel()))
    assert not empty.success and empty.error_code == ExtractFeatures.Response.INVALID_MODEL
    broken = ok.model
    broken.deformed.weights = list(broken.deformed.weights)[:-1]
    answer = ros_client.call(extract, ExtractFeatures.Request(model=broken))
    assert not answer.success and answer.error_code == ExtractFeatures.Response.INVALID_MODEL


def test_topic_path_skips_bad_scans(nodes, ros_client):
    from pegflex_common.qos import PIPELINE_QOS
    node = ros_client.node
    got_models, got_features = [], []
    done = threading.Event()
    # the nodes' latched profile: a model or features published before feature_node's writer
    # matched this reader still come (a volatile reader lost them once on CI: no features in
    # 30 s after 'good' was modelled; the graph's publisher count is no match of this reader)
    models = node.create_subscription(DeformationModel, '/pegflex/deformation',
                                      got_models.append, PIPELINE_QOS)

    def on_features(msg):
        got_features.append(msg)
        done.set()
    features = node.create_subscription(ObjectFeatures, '/pegflex/features', on_features,
                                        PIPELINE_QOS)
    publisher = node.create_publisher(ScannedObject, '/pegflex/scan', 10)
    deformation, feature_node = nodes
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() < 1 or models.get_publisher_count() < 1 or \
            features.get_publisher_count() < 1:
        assert time.monotonic() < deadline, 'the nodes never matched the test topics'
        time.sleep(0.05)
    for scan, _, _, _ in bad_scans()[:-1]:
        scan.object_id = 'bad'
        publisher.publish(scan)
    publisher.publish(scanned('strip_60', 'good'))
    assert done.wait(30.0), deformation.output() + feature_node.output()
    while not got_models and time.monotonic() < deadline + 30.0:
        time.sleep(0.01)
    assert [m.object_id for m in got_models] == ['good']
    assert got_features[0].object_id == 'good' and len(got_features[0].values) == 8
    assert abs(got_models[0].tip_deflection - 0.01025) < 1.5e-3
    deformation.wait_for_output('not modelled')


def test_a_burst_of_50_scans_10_ms_apart_is_modelled_whole(nodes, ros_client):
    """Every scan of a 100 Hz burst is modelled: the queues on the way keep them all."""
    from conftest import subscribed, wait_until
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    burst = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)  # the test's queues
    node = ros_client.node
    arrived = {'models': [], 'features': [], 'burst': False}
    lock = threading.Lock()

    def keep(kind):
        def on(msg):
            with lock:
                if not arrived['burst'] or msg.object_id.startswith('burst-'):
                    arrived[kind].append((time.monotonic(), msg.object_id))
        return on
    models = node.create_subscription(DeformationModel, '/pegflex/deformation', keep('models'),
                                      burst)
    features = node.create_subscription(ObjectFeatures, '/pegflex/features', keep('features'),
                                        burst)
    publisher = node.create_publisher(ScannedObject, '/pegflex/scan', burst)
    deformation, _ = nodes
    assert wait_until(lambda: subscribed(node, publisher, 'deformation_node') and
                      models.get_publisher_count() >= 1 and
                      features.get_publisher_count() >= 1, 30.0), deformation.output()
    # The path deformation_node -> feature_node must be matched too, which this process cannot
    # see in the graph: a warm-up scan whose features arrive proves it (sent again until then).
    for attempt in range(30):
        publisher.publish(scanned('strip_60', f'warm-up-{attempt}'))
        if wait_until(lambda: arrived['features'], 1.0):
            break
    assert arrived['features'], deformation.output()
    with lock:  # from here on only the burst counts (a late warm-up is not recorded)
        arrived['models'].clear()
        arrived['features'].clear()
        arrived['burst'] = True
    count = 50
    scans = [scanned('strip_60' if i % 2 else 'strip_80', f'burst-{i}') for i in range(count)]
    started = time.monotonic()
    for i, scan in enumerate(scans):  # 10 ms apart, each on its own deadline
        publisher.publish(scan)
        time.sleep(max(0.0, started + (i + 1) * 0.01 - time.monotonic()))
    sent = time.monotonic() - started
    assert wait_until(lambda: len(arrived['features']) >= count, 60.0), \
        (f"{len(arrived['models'])} models, {len(arrived['features'])} features of {count}\n"
         + deformation.output()[-3000:])
    with lock:
        ids = [object_id for _, object_id in arrived['models']]
        last = arrived['models'][-1][0]
    assert sorted(ids) == sorted(s.object_id for s in scans)
    assert sorted(f for _, f in arrived['features']) == sorted(ids)
    print(f'burst: {count} scans published in {sent:.3f} s, all {count} modelled '
          f'{last - started:.2f} s after the first ({(last - started) / count * 1e3:.0f} ms '
          'per scan)')


def test_an_invalid_start_up_parameter_is_refused_like_a_param_set(spawn, ros_exe):
    """-p model:=bogus meets the rule `param set` applies: one FATAL line, exit code 2."""
    node = spawn(ros_exe('pegflex_model', 'deformation_node'), '--ros-args',
                 '-p', 'model:=bogus')
    assert node.popen.wait(60) == 2, node.output()
    assert "invalid start-up parameter: unknown model 'bogus'" in node.output()
    assert 'Traceback' not in node.output()


def test_the_size_bounds_are_parameters_and_refuse_with_the_bound(spawn, ros_exe, ros_client):
    node = spawn(ros_exe('pegflex_model', 'deformation_node'), '--ros-args',
                 '-p', 'max_length:=0.05')
    node.wait_for_output('deformation_node ready')
    compute = ros_client.node.create_client(ComputeDeformation, '/pegflex/compute_deformation')
    long = ros_client.call(compute, ComputeDeformation.Request(object=scanned('strip_80')))
    assert not long.success and long.error_code == Codes.INVALID_MESH
    assert '0.005 .. 0.05 m' in long.message and 'in metres' in long.message
    short = ros_client.call(compute, ComputeDeformation.Request(object=scanned('strip_40')))
    assert short.success, short.message
    bad = spawn(ros_exe('pegflex_model', 'deformation_node'), '--ros-args',
                '-p', 'min_length:=0.2', '-p', 'max_length:=0.1')
    assert bad.popen.wait(60) == 2, bad.output()  # refused at start: one line, the rule
    assert 'min_length < max_length' in bad.output() and 'Traceback' not in bad.output()


def test_the_grasped_end_travels_with_the_scan_and_the_model(nodes, ros_client):
    from pegflex_model.catalogue import make_notched_mesh
    from scipy.spatial.transform import Rotation
    mesh = make_notched_mesh(0.07, 0.015, 0.002, 0.008, 0.012, 0.001)  # notch near min x
    compute = ros_client.node.create_client(ComputeDeformation, '/pegflex/compute_deformation')
    models = {}
    for end in ('', 'min_x', 'max_x', 'point'):
        scan = ScannedObject(object_id=f'notched-{end}',
                             mesh=mesh_to_msg(mesh.vertices, mesh.faces),
                             material=Material(density=1150.0, youngs_modulus=3.6e6,
                                               poisson_ratio=0.49),
                             grasp_depth=0.0068, grasp_end=end)
        scan.grasp_point.x = 0.075  # with point: the max-x end
        answer = ros_client.call(compute, ComputeDeformation.Request(object=scan))
        assert answer.success, answer.message
        models[end] = answer.model
    assert models[''].grasp_end == 'heavier' and models['min_x'].grasp_end == 'min_x'
    assert models['min_x'].tip_deflection > 2.0 * models['max_x'].tip_deflection
    assert models['point'].tip_deflection == models['max_x'].tip_deflection
    assert models[''].tip_deflection == models['max_x'].tip_deflection  # the heavier half
    m = models['min_x']
    assert m.grasp_depth == pytest.approx(0.0068)
    # scan_pose places the scanned mesh in frame gripper exactly as the model did
    p, q = m.scan_pose.position, m.scan_pose.orientation
    rotation = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    local = (mesh.vertices - [p.x, p.y, p.z]) @ rotation
    assert local[:, 0].min() == pytest.approx(-0.0068, abs=1e-9)
    assert local[:, 0].max() == pytest.approx(m.free_length, abs=1e-9)
    # the held end is the mesh's min-x end: its vertices lie grasp_depth behind the clamp line
    ends = mesh.vertices[:, 0] == mesh.vertices[:, 0].min()
    assert local[ends, 0] == pytest.approx(-0.0068, abs=1e-9)
    bad = ScannedObject(object_id='bad-end', mesh=mesh_to_msg(mesh.vertices, mesh.faces),
                        material=Material(density=1150.0, youngs_modulus=3.6e6),
                        grasp_depth=0.0068, grasp_end='tip')
    answer = ros_client.call(compute, ComputeDeformation.Request(object=bad))
    assert not answer.success and answer.error_code == Codes.INVALID_GRASP
    assert 'grasp_end must be one of heavier, min_x, max_x, point' in answer.message


@pytest.mark.parametrize('value, reason', [
    ('0', 'Parameter grid_u out of range. Min: 1, Max: 64, value: 0'),
    ('abc', "Trying to set parameter 'grid_u' to 'abc' of type 'STRING', expecting type "
            "'INTEGER'"),
])
def test_feature_node_refuses_a_bad_start_up_value_in_one_line(spawn, ros_exe, value, reason):
    """Outside the declared range, or of the wrong type: one FATAL line, exit code 2."""
    node = spawn(ros_exe('pegflex_model', 'feature_node'), '--ros-args',
                 '-p', f'grid_u:={value}')
    assert node.popen.wait(60) == 2, node.output()
    fatal = [line for line in node.output().splitlines() if '[FATAL]' in line]
    assert len(fatal) == 1 and 'invalid start-up parameter' in fatal[0] and reason in fatal[0]
    assert '[feature_node]:' in fatal[0], fatal     # the node's name, not its class's
    assert 'Traceback' not in node.output()


def test_a_packed_scan_is_the_same_object_as_a_shape_msgs_one(nodes, ros_client):
    from pegflex_model.conversions import pack_mesh
    compute = ros_client.node.create_client(ComputeDeformation, '/pegflex/compute_deformation')
    obj = CATALOGUE['strip_60']
    plain = scanned('strip_60')
    packed = scanned('strip_60')
    packed.mesh = type(packed.mesh)()
    packed.mesh_vertices, packed.mesh_triangles = pack_mesh(obj.mesh.vertices, obj.mesh.faces)
    a = ros_client.call(compute, ComputeDeformation.Request(object=plain, pitch=0.1))
    b = ros_client.call(compute, ComputeDeformation.Request(object=packed, pitch=0.1))
    assert a.success and b.success, (a.message, b.message)
    assert b.model.tip_deflection == a.model.tip_deflection
    assert list(b.model.section_inertia) == list(a.model.section_inertia)
    assert list(b.model.centerline_z) == list(a.model.centerline_z)
    both = scanned('strip_60')
    both.mesh_vertices, both.mesh_triangles = packed.mesh_vertices, packed.mesh_triangles
    ragged = scanned('strip_60')
    ragged.mesh = type(ragged.mesh)()
    ragged.mesh_vertices = list(packed.mesh_vertices)[:-1]
    ragged.mesh_triangles = packed.mesh_triangles
    outside = scanned('strip_60')
    outside.mesh = type(outside.mesh)()
    outside.mesh_vertices = packed.mesh_vertices
    outside.mesh_triangles = [0, 1, 10_000] + list(packed.mesh_triangles)[3:]
    for scan, text in ((both, 'carries its mesh twice'), (ragged, 'expected multiples of 3'),
                       (outside, '')):
        answer = ros_client.call(compute, ComputeDeformation.Request(object=scan, pitch=0.0))
        assert not answer.success and answer.error_code == Codes.INVALID_MESH, answer.message
        assert text in answer.message


def test_noisy_and_one_sided_scans_are_modelled_with_their_verdict_and_non_strips_refused(
        nodes, ros_client):
    """Issue #12 items 3, 4 over real DDS: the goals hold through deformation_node."""
    from pegflex_model.scans import dense, noisy, non_strips, one_sided
    compute = ros_client.node.create_client(ComputeDeformation, '/pegflex/compute_deformation')
    obj = CATALOGUE['strip_60']

    def ask(vertices, faces, object_id):
        scan = scanned('strip_60', object_id)
        scan.mesh = mesh_to_msg(vertices, faces)
        return ros_client.call(compute, ComputeDeformation.Request(object=scan), timeout=60.0)
    clean = ask(obj.mesh.vertices, obj.mesh.faces, 'clean')
    assert clean.success and clean.model.section_method == 'slice', clean.message
    assert clean.model.scan_watertight and clean.model.scan_open_edges == 0
    reference = clean.model.tip_deflection
    rough = ask(*noisy(*dense(obj.mesh.vertices, obj.mesh.faces), 0.0005, 0), 'noisy')
    assert rough.success, rough.message
    m = rough.model
    assert abs(m.tip_deflection / reference - 1.0) < 0.05
    assert m.section_method == 'robust' and m.scan_watertight
    assert abs(m.scan_noise - 0.0005) < 0.00015 and 'robust sections' in m.scan_verdict
    assert abs(m.length - 0.06) < 0.0005  # not the outermost noisy vertices
    above = ask(*one_sided(obj.mesh.vertices, obj.mesh.faces), 'one-sided')
    assert above.success, above.message
    m = above.model
    assert abs(m.tip_deflection / reference - 1.0) < 0.10
    assert m.section_method == 'slice_closed' and not m.scan_watertight
    assert m.scan_open_edges > 0 and 'open (' in m.scan_verdict
    assert clean.model.scan_on_support == m.scan_on_support == -1.0   # no support plane given
    # a noisy scan from above with the conveyor's plane (the mesh frame's z = its floor): the
    # bottom is the plane, not the walls' noisy rim
    scan = scanned('strip_60', 'above-noisy-on-its-support')
    scan.mesh = mesh_to_msg(*noisy(*one_sided(*dense(obj.mesh.vertices, obj.mesh.faces)),
                                   0.0005, 0))
    scan.support_point.z = float(np.min(np.asarray(obj.mesh.vertices)[:, 2]))
    scan.support_normal.z = 1.0
    on = ros_client.call(compute, ComputeDeformation.Request(object=scan), timeout=60.0)
    assert on.success, on.message
    assert on.model.section_method == 'robust' and on.model.scan_on_support == 1.0
    assert 'bottom on the support plane' in on.model.scan_verdict
    assert abs(on.model.tip_deflection / reference - 1.0) < 0.05
    for name, text in (('L thick', 'the centreline is not straight'),
                       ('fork', 'the part branches')):
        refused = ask(*non_strips()[name], name)
        assert not refused.success and refused.error_code == Codes.INVALID_MESH
        assert text in refused.message and 'expected' in refused.message
