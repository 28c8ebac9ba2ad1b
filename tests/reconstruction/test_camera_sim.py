"""Camera simulation properties that hold whatever the reconstruction does: the weak texture setting has less
contrast and a highlight, the sweep follows the kinematics, and the stage's heavy libraries load lazily."""

import subprocess
import sys

import numpy as np
import pytest

from carmnav.reconstruction import CaptureConfig, gantry_mount, simulate_capture

pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def phantom():
    from carmnav.phantom import make_phantom

    return make_phantom(0)


def _skin_pixels(cap):
    im = cap.images[0].astype(float)
    skin = (im[..., 0] > im[..., 2] + 30) & (im.min(axis=2) < 215)  # skin is red-dominant; markers are white
    return im[skin].mean(axis=1)


def test_weak_texture_has_less_contrast_and_a_highlight(phantom):
    kw = dict(n_images=2, width=200, height=150, noise_sigma=0.0)
    tex = simulate_capture(phantom, CaptureConfig(texture="textured", **kw))
    weak = simulate_capture(phantom, CaptureConfig(texture="weak", **kw))
    g_tex, g_weak = _skin_pixels(tex), _skin_pixels(weak)
    # local contrast: the spread of neighbouring-pixel differences on the skin
    assert np.std(np.diff(g_weak)) < 0.6 * np.std(np.diff(g_tex))
    nohl = simulate_capture(phantom, CaptureConfig(texture="weak", specular=0.0, **kw))
    assert _skin_pixels(weak).max() > _skin_pixels(nohl).max() + 10  # the ring light's highlight


def test_camera_poses_are_fk_times_the_mount(phantom):
    from carmnav.demo._room import demo_base_pose
    from carmnav.kinematics import load_device

    cap = simulate_capture(phantom, CaptureConfig(n_images=3, width=96, height=72, orbital_range_deg=(-20, 20)))
    dev = load_device("arcadis-varic")
    for q, pose in zip(cap.q, cap.tracker_from_camera, strict=True):
        assert np.allclose(pose, demo_base_pose() @ dev.fk(q) @ gantry_mount(dev), atol=1e-9)
    assert np.allclose(np.degrees(cap.q[:, 7]), [-20, 0, 20])
    # the camera looks down at the patient (+z up in the tracker) and the phantom lies in front of it
    assert np.all(cap.tracker_from_camera[:, 2, 2] < -0.5)


def test_importing_the_stage_loads_no_heavy_library():
    code = ("import sys, carmnav, carmnav.reconstruction, carmnav.cli; "
            "print(sorted(m for m in ('open3d', 'pycolmap', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def _views_per_marker(cap, tol_px=1.0):
    """For each marker, the views with a detected disc within ``tol_px`` of its analytic projection."""
    from carmnav.geometry import invert
    from carmnav.reconstruction import detect_markers

    k = cap.intrinsics
    count = np.zeros(len(cap.markers_tracker), int)
    for i, im in enumerate(cap.images):
        cam = invert(cap.tracker_from_camera[i])
        uv = k.project(cap.markers_tracker @ cam[:3, :3].T + cam[:3, 3])
        for d in detect_markers(im, i):
            e = np.linalg.norm(uv - d.uv, axis=1)
            count[np.argmin(e)] += e.min() < tol_px
    return count


def test_the_default_sweep_sees_every_marker_from_three_views_the_plain_orbital_one_does_not(phantom):
    kw = dict(n_images=16, width=320, height=240)
    wide = _views_per_marker(simulate_capture(phantom, CaptureConfig(**kw)))
    plain = _views_per_marker(simulate_capture(phantom, CaptureConfig(orbital_range_deg=(-35, 35),
                                                                      cart_shift_mm_per_deg=0.0, **kw)))
    assert np.all(wide >= 3), wide
    assert np.sum(plain < 3) >= 3, plain  # the flank markers, seen at grazing angles only


def test_the_cart_moves_sideways_with_the_orbital_angle(phantom):
    cap = simulate_capture(phantom, CaptureConfig(n_images=3, width=96, height=72, orbital_range_deg=(-40, 40),
                                                  cart_shift_mm_per_deg=5.0))
    assert np.allclose(cap.q[:, 0], [-200.0, 0.0, 200.0])
    # base x is the tracker's +y in the demo room: the camera ends up 200 mm further out on either side
    plain = simulate_capture(phantom, CaptureConfig(n_images=3, width=96, height=72, orbital_range_deg=(-40, 40),
                                                    cart_shift_mm_per_deg=0.0))
    assert np.allclose(cap.tracker_from_camera[:, 1, 3] - plain.tracker_from_camera[:, 1, 3], [-200, 0, 200])
