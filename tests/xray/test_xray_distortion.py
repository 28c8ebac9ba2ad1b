"""Image-intensifier distortion: simulate a dot-grid exposure, distort it, calibrate a polynomial correction from
the image alone and compare with the simulation's ground truth (a different functional form: no inverse crime)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("spekpy")
pytest.importorskip("xraydb")

from scipy.spatial import cKDTree  # noqa: E402

from carmnav import xray  # noqa: E402
from carmnav.errors import InputError  # noqa: E402
from carmnav.geometry import Projector  # noqa: E402

PROJ = Projector(1000.0, (300, 300), (1.0, 1.0), tracker_from_source=np.eye(4))


@pytest.fixture(scope="module")
def grid_shot():
    mass = xray.dot_grid_mass(PROJ, pitch_mm=10.0, field_radius_mm=148.0)
    model = xray.PhysicsModel(detector="ii", scatter=None, mas=0.05)
    return xray.physics_from_mass({"steel": mass}, PROJ, model, rng=0)


def _test_points(r_max=130.0):
    g = np.stack(np.meshgrid(np.linspace(-r_max, r_max, 27), np.linspace(-r_max, r_max, 27)), -1).reshape(-1, 2)
    return g[np.hypot(*g.T) < r_max]


def test_model_is_pincushion_plus_twist_and_inverts():
    d = xray.IIDistortion(k1=0.05, k2=0.0, twist_rad=0.02, shift_mm=(0.0, 0.0), radius_mm=150.0)
    p = np.array([[150.0, 0.0]])
    q = d.distort(p)
    np.testing.assert_allclose(q, [[150.0 * 1.05, 150.0 * 0.02]])  # outwards by k1 r^2, turned by twist r^2
    g = _test_points()
    np.testing.assert_allclose(d.undistort(d.distort(g)), g, atol=1e-6)


def test_dot_grid_calibration_recovers_the_true_distortion(grid_shot):
    dist = xray.IIDistortion()
    observed = xray.distort_image(grid_shot.log, PROJ, dist)
    corr = xray.calibrate_dot_grid(observed, PROJ, pitch_mm=10.0)
    assert corr.n_dots > 600 and corr.residual_mm < 0.3
    g = _test_points()
    raw = np.hypot(*(dist.distort(g) - g).T)
    err = np.hypot(*(corr.correct(dist.distort(g)) - g).T)
    assert raw.max() > 4.0  # the distortion is real: several mm at the rim
    assert err.max() < 0.3 and np.median(err) < 0.1
    # dewarping the observed image puts the dots back where the undistorted exposure has them
    ideal = xray.detect_dots(grid_shot.log, PROJ)
    back = xray.detect_dots(xray.dewarp_image(observed, PROJ, corr), PROJ)
    back = back[np.hypot(*back.T) < 130.0]
    d, _ = cKDTree(ideal).query(back)
    assert len(back) > 400 and np.percentile(d, 95) < 0.05 and d.max() < 0.3


def test_too_few_dots_is_refused(grid_shot):
    sparse = xray.dot_grid_mass(PROJ, pitch_mm=60.0, field_radius_mm=148.0)
    shot = xray.physics_from_mass({"steel": sparse}, PROJ, xray.PhysicsModel(detector="ii", scatter=None, mas=0.05),
                                  rng=0)
    with pytest.raises(InputError, match="dots"):
        xray.calibrate_dot_grid(shot.log, PROJ, pitch_mm=60.0)
    with pytest.raises(InputError, match="pitch"):
        xray.calibrate_dot_grid(grid_shot.log, PROJ, pitch_mm=0.0)


def test_cli_grid_then_calibrate_writes_a_correction_that_matches_the_truth(tmp_path, capsys):
    from carmnav.cli._main import main
    from carmnav.io import read_json, read_xray

    def run(*argv):
        try:
            main(list(argv))
        except SystemExit as e:
            return e.code
        return 0

    assert run("ii-grid", str(tmp_path / "grid.npy"), "--size", "200", "--spacing-mm", "1.5", "--k1", "0.05",
               "--twist-deg", "1.0") == 0
    side = read_json(tmp_path / "grid.json")
    truth = side["ii_distortion"]
    assert run("ii-calibrate", str(tmp_path / "grid.json"), "--out", str(tmp_path / "corr.json"),
               "--dewarp", str(tmp_path / "grid.json")) == 0
    corr = xray.read_correction(tmp_path / "corr.json")
    dist = xray.IIDistortion(k1=truth["k1"], k2=truth["k2"], twist_rad=np.radians(truth["twist_deg"]),
                             shift_mm=tuple(truth["shift_mm"]), radius_mm=truth["radius_mm"])
    g = _test_points(0.85 * truth["radius_mm"])
    assert np.hypot(*(corr.correct(dist.distort(g)) - g).T).max() < 0.4
    assert read_xray(tmp_path / "grid_dewarped.json").image.shape == (200, 200)
    capsys.readouterr()
    assert run("ii-calibrate", str(tmp_path / "grid.json"), "--pitch-mm", "45", "--out",
               str(tmp_path / "bad.json")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("carmnav: error: ") and "dots" in err[0]
    assert not (tmp_path / "bad.json").exists()
