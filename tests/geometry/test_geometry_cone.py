"""XRayCone: inside test and signed distance against brute force over a densely sampled cone surface."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from carmnav.errors import GeometryError
from carmnav.geometry import Projector, XRayCone, apply, from_rotvec

SDD = 100.0
POSE = from_rotvec([0.3, -0.5, 0.9], [10.0, -20.0, 30.0])
# Off-centre principal point: an asymmetric pyramid.
PROJ = Projector(SDD, (40, 60), (1.0, 1.0), principal_point_px=(25.0, 15.0), tracker_from_source=POSE)
# Principal point off the detector: the central beam misses the pyramid (the detector is shifted sideways).
OFF_AXIS = Projector(SDD, (40, 60), (1.0, 1.0), principal_point_px=(-30.0, 15.0), tracker_from_source=POSE)


def _surface_samples(shape, t_max=3.0, nt=600, ns=1200, proj=PROJ):
    """Points on the cone's lateral surface (source frame) and the half-diagonal of a sampling cell, mm."""
    t = np.linspace(0.0, t_max, nt)
    if shape == "rectangular":
        x0, x1, y0, y1 = proj.detector_extent_mm
        outline = []
        for (xa, ya), (xb, yb) in [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)),
                                   ((x0, y1), (x0, y0))]:
            s = np.linspace(0, 1, ns // 4 + 1)[:, None]
            outline.append(np.c_[xa + s * (xb - xa), ya + s * (yb - ya), np.full(len(s), SDD)])
        outline = np.concatenate(outline)
    else:
        phi = np.linspace(0, 2 * np.pi, ns, endpoint=False)
        r = 20.0
        outline = np.c_[r * np.cos(phi), r * np.sin(phi), np.full(ns, SDD)]
    pts = (t[:, None, None] * outline[None]).reshape(-1, 3)
    # Cell sizes: along a generator and across (the outline spacing grows with t).
    d_gen = t[1] * np.max(np.linalg.norm(outline, axis=1))
    d_across = t_max * np.max(np.linalg.norm(np.diff(outline, axis=0), axis=1))
    return pts, 0.5 * np.hypot(d_gen, d_across)


def _cone(shape, proj=PROJ):
    return XRayCone.from_projector(proj, shape=shape, radius_mm=20.0 if shape == "circular" else None)


def _inside_by_projection(shape, p_src, proj=PROJ):
    """Independent inside test: in front of the apex, and the ray hits the detector outline's interior."""
    z = p_src[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = p_src[:, 0] * SDD / z
        y = p_src[:, 1] * SDD / z
    if shape == "rectangular":
        x0, x1, y0, y1 = proj.detector_extent_mm
        inside = (x > x0) & (x < x1) & (y > y0) & (y < y1)
    else:
        inside = x**2 + y**2 < 20.0**2
    return (z > 0) & inside


@pytest.mark.parametrize("shape, proj", [("rectangular", PROJ), ("circular", PROJ), ("rectangular", OFF_AXIS)],
                         ids=["rectangular", "circular", "off-axis"])
def test_signed_distance_matches_brute_force(shape, proj):
    rng = np.random.default_rng(0)
    cone = _cone(shape, proj)
    surf, err = _surface_samples(shape, proj=proj)
    tree = cKDTree(surf)
    # Points all around the apex (both sides), within 150 mm, so the nearest surface point is sampled.
    p_src = rng.normal(size=(300, 3))
    p_src *= rng.uniform(1, 150, size=(300, 1)) / np.linalg.norm(p_src, axis=1, keepdims=True)
    z = rng.uniform(5, 140, 100)
    # Many in front, through the detector.
    centre = np.mean(np.reshape(proj.detector_extent_mm, (2, 2)), axis=1) / SDD
    p_src[:100] = np.c_[(centre + rng.uniform(-0.35, 0.35, (100, 2))) * z[:, None], z]
    sd = cone.signed_distance(apply(POSE, p_src))
    brute, _ = tree.query(p_src)
    assert np.all(brute >= np.abs(sd) - 1e-9), "signed distance is larger than the distance to a surface point"
    assert np.all(brute - np.abs(sd) <= err + 1e-9), f"max excess {np.max(brute - np.abs(sd)):.3f} > {err:.3f}"
    inside = _inside_by_projection(shape, p_src, proj)
    np.testing.assert_array_equal(sd < 0, inside)
    np.testing.assert_array_equal(cone.contains(apply(POSE, p_src)), inside)
    assert 10 < inside.sum() < 290  # both kinds present


@pytest.mark.parametrize("shape", ["rectangular", "circular"])
def test_axis_inside_and_behind_apex_outside(shape):
    cone = _cone(shape)
    axis = np.array([0.0, 0.0, 1.0])
    depths = np.array([1.0, 50.0, 100.0, 400.0])
    on_axis = apply(POSE, depths[:, None] * axis)
    assert cone.contains(on_axis).all()
    sd = cone.signed_distance(on_axis)
    if shape == "circular":
        half = np.arctan2(20.0, SDD)
        np.testing.assert_allclose(sd, -depths * np.sin(half), rtol=1e-12)
    else:
        # Distance to the nearest face plane through the apex; face half-angles from the detector extent.
        x0, x1, y0, y1 = PROJ.detector_extent_mm
        half = np.arctan(np.array([-x0, x1, -y0, y1]) / SDD)
        np.testing.assert_allclose(sd, -depths * np.sin(half.min()), rtol=1e-12)
    behind = apply(POSE, -depths[:, None] * axis + np.array([0.5, -0.3, 0.0]) * depths[:, None] * 0.1)
    assert not cone.contains(behind).any()
    np.testing.assert_allclose(cone.signed_distance(behind),
                               np.linalg.norm(behind - POSE[:3, 3], axis=1), rtol=1e-12)
    # The apex itself is on the surface.
    np.testing.assert_allclose(cone.signed_distance(POSE[:3, 3]), [0.0], atol=1e-12)


def test_detector_corners_on_surface_and_pixel_centres_inside():
    cone = _cone("rectangular")
    np.testing.assert_allclose(cone.signed_distance(PROJ.detector_corners()), 0, atol=1e-9)
    src, d = PROJ.rays()
    assert cone.contains(src + 500 * d).all()  # every pixel's ray is in the beam
    # Just beyond the outer pixel edge is outside.
    x0, x1, y0, y1 = PROJ.detector_extent_mm
    outside = apply(POSE, [[x1 + 0.01, 0, SDD], [0, y0 - 0.01, SDD]])
    assert not cone.contains(outside).any()
    np.testing.assert_allclose(cone.signed_distance(outside), 0.01 * SDD / np.hypot(SDD, [x1, y0]), rtol=1e-6)


def test_circular_default_radius_and_errors():
    cone = XRayCone.from_projector(PROJ, shape="circular")
    assert cone.radius_mm == pytest.approx(20.0)  # half the shorter side (40 rows x 1 mm)
    with pytest.raises(GeometryError):
        XRayCone.from_projector(PROJ, shape="circular", radius_mm=-1.0)
    with pytest.raises(GeometryError):
        XRayCone.from_projector(PROJ, shape="hexagonal")
