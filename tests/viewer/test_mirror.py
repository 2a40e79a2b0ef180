"""The scene mirror: every visible geom of every task, body poses batched and sent only when
they move."""

import mujoco
import numpy as np
import pytest

from kinbi.tasks import list_tasks, make_task
from kinbi.viewer.geoms import VISIBLE_GROUPS, capsule_mesh, geom_rgba, geom_visuals
from kinbi.viewer.mirror import BodyPoses, SceneMirror
from kinbi.viewer.server import free_port, start_server


@pytest.mark.parametrize("task", list_tasks())
def test_every_visible_geom_of_every_task_is_drawn(task):
    model = make_task(task).model
    visuals, unsupported = geom_visuals(model)
    visible = [g for g in range(model.ngeom)
               if model.geom_group[g] < VISIBLE_GROUPS and geom_rgba(model, g)[3] > 0]
    assert unsupported == [] and [v.geom for v in visuals] == visible
    for v in visuals:
        assert v.body == model.geom_bodyid[v.geom] and 0 < v.opacity <= 1
        if model.geom_type[v.geom] == mujoco.mjtGeom.mjGEOM_MESH:  # the model's own mesh
            m = model.geom_dataid[v.geom]
            assert len(v.vertices) == model.mesh_vertnum[m]
            assert len(v.faces) == model.mesh_facenum[m] and v.faces.max() < len(v.vertices)
        elif model.geom_type[v.geom] == mujoco.mjtGeom.mjGEOM_BOX:
            assert np.allclose(v.size, 2 * model.geom_size[v.geom])


def test_capsule_mesh_is_closed_with_outward_faces():
    r, h = 0.02, 0.05
    verts, faces = capsule_mesh(r, h)
    tri = verts[faces].astype(float)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    axis_point = np.c_[np.zeros((len(centre), 2)), np.clip(centre[:, 2], -h, h)]
    keep = np.linalg.norm(normal, axis=1) > 1e-12  # the poles' degenerate triangles
    assert np.all(np.sum(normal[keep] * (centre[keep] - axis_point[keep]), axis=1) > 0)
    dist = np.linalg.norm(verts - np.c_[np.zeros((len(verts), 2)),
                                        np.clip(verts[:, 2], -h, h)], axis=1)
    assert np.allclose(dist, r, atol=1e-6) and np.isclose(verts[:, 2].max(), h + r)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                    axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # watertight


def test_interpolation_ends_at_both_keyframes_and_stays_unit():
    rng = np.random.default_rng(0)
    q0, q1 = rng.normal(size=(2, 5, 4))
    a = BodyPoses(rng.normal(size=(5, 3)), q0 / np.linalg.norm(q0, axis=1, keepdims=True))
    b = BodyPoses(rng.normal(size=(5, 3)), q1 / np.linalg.norm(q1, axis=1, keepdims=True))
    assert a.interpolate(b, 0.0) is a and a.interpolate(b, 1.0) is b
    mid = a.interpolate(b, 0.5)
    assert np.allclose(mid.position, (a.position + b.position) / 2)
    assert np.allclose(np.linalg.norm(mid.wxyz, axis=1), 1.0)


def test_only_bodies_that_moved_are_sent():
    env = make_task("lift")
    server = start_server(port=free_port())
    try:
        mirror = SceneMirror(server)
        mirror.build(env.model)
        names = {env.model.body(int(b)).name for b in mirror.bodies}
        assert {"left/panda_link0", "right/panda_hand", "cup"} <= names
        poses = mirror.capture(env.data)
        assert mirror.show(poses) == len(mirror.bodies)  # first push: everything
        assert mirror.show(poses) == 0
        moved = BodyPoses(poses.position.copy(), poses.wxyz.copy())
        moved.position[3] += 0.01
        assert mirror.show(moved) == 1 and mirror.messages == 2 * (len(mirror.bodies) + 1)
        handle = server.scene.get_handle_by_name(mirror.node_names[0])
        assert handle is not None
        mirror.clear()
        assert server.scene.get_handle_by_name("/scene/cup") is None
    finally:
        server.stop()
