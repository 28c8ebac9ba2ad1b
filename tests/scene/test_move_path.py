"""What a joint move sends to the browser, and in which order (the path whose time docs/scene.md, "Joint-move
latency", breaks down): only the poses of the frames that moved, as transforms (no mesh sent again), in one batch
flushed before the panels' texts and the DRR image; the coarse DRR on one numba thread is the same image; the
see-through parts are drawn as one layer unless asked for both; the frames' quaternions agree with two libraries."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from _igtl_peer import free_port as _free_port
from carmnav.errors import InputError


def _record(srv) -> list:
    """The messages the server queues for every tab from now on, in order."""
    buf = srv.server._websock_server._broadcast_buffer
    seen, push = [], buf.push

    def recording_push(message):
        seen.append(message)
        push(message)

    buf.push = recording_push
    return seen


def test_a_joint_move_sends_only_the_moved_frames_first(server):
    model = server.model
    before = model.frames()
    seen = _record(server)
    server._joint_moved(7, 40.0)  # the orbital slider to 40 deg, as the browser's update does
    after = model.frames()
    moved = {f"/{k}" for k in after if k in before and not np.allclose(after[k], before[k], atol=1e-12)}
    # the independent expectation: forward kinematics says the orbital joint moves the C and what it carries
    assert moved == {"/carm/orbital", "/carm/source", "/carm/detector"}
    kinds = [type(m).__name__ for m in seen]
    pose = [i for i, k in enumerate(kinds) if k in ("SetOrientationMessage", "SetPositionMessage")]
    assert {seen[i].name for i in pose} == moved  # nothing else re-posed
    assert not any("Mesh" in k for k in kinds)  # no geometry sent again
    gui = [i for i, k in enumerate(kinds) if k == "GuiUpdateMessage"]
    image = [i for i in gui if "_data" in seen[i].updates]
    assert pose and gui and image
    assert max(pose) < min(gui)  # the 3D update before the panels' texts and the DRR image
    for i in pose:  # and the poses sent are the new ones (mm to m)
        t = after[seen[i].name[1:]]
        if kinds[i] == "SetPositionMessage":
            assert np.allclose(seen[i].position, t[:3, 3] * 1e-3)
        else:
            w, x, y, z = seen[i].wxyz
            assert np.allclose(t[:3, :3] @ [1.0, 0, 0], [1 - 2 * (y * y + z * z), 2 * (x * y + w * z),
                                                         2 * (x * z - w * y)], atol=1e-9)


def test_the_coarse_preview_on_one_thread_is_the_same_image(demo_model):
    import numba

    from carmnav.scene._viser import _numba_threads

    demo_model.set_joint(7, np.radians(5.0))
    with _numba_threads(None):
        every = demo_model.preview(16)
    counts = {}

    def one_thread():
        with _numba_threads(1):
            counts["inside"] = numba.get_num_threads()
            counts["image"] = demo_model.preview(16)
            counts["main"] = main_count[0]
        counts["after"] = numba.get_num_threads()

    main_count = [numba.get_num_threads()]
    t = threading.Thread(target=one_thread)
    t.start()
    t.join()
    assert counts["inside"] == 1 and counts["after"] == numba.get_num_threads() == main_count[0]
    assert every.std() > 0.1  # the phantom is in the beam: a real image
    np.testing.assert_array_equal(counts["image"], every)  # one pixel, one thread: the same sums either way


def test_see_through_parts_are_one_layer_unless_asked(demo_model):
    from carmnav.scene import serve

    see_through = [n for n, p in demo_model.parts.items() if p.opacity < 1 and p.kind in ("skin", "cone")]
    assert see_through
    for side in ("front", "double"):
        srv = serve(demo_model, port=_free_port(), see_through_side=side)
        try:
            assert {srv.meshes[n].side for n in see_through} == {side}
            assert srv.meshes["bone"].side == "front"
        finally:
            srv.stop()
    with pytest.raises(InputError, match="see_through_side"):
        serve(demo_model, port=_free_port(), see_through_side="back")


def test_frame_quaternions_agree_with_viser_and_scipy():
    from scipy.spatial.transform import Rotation
    from viser import transforms as vtf

    from carmnav.scene._viser import _wxyz

    rng = np.random.default_rng(3)
    rots = list(Rotation.random(200, random_state=rng).as_matrix())
    # the awkward ones: identity, half turns about each axis and about a diagonal, tiny angles
    rots += [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
             Rotation.from_rotvec(np.pi * np.array([1, 1, 0]) / np.sqrt(2)).as_matrix(),
             Rotation.from_rotvec([1e-9, 0, 0]).as_matrix()]
    for r in rots:
        q = _wxyz(r)
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[0] >= 0
        ref = vtf.SO3.from_matrix(r).wxyz
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-9  # the same rotation (q and -q are)
        assert np.allclose(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), r, atol=1e-9)  # scalar last
