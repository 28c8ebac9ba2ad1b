"""The physics model on the spine phantom (agreement with the monochromatic DRR, bone contrast, an implant) and
``carmnav drr --physics`` (both images and sidecars, bad input exits 2)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("spekpy")
pytest.importorskip("xraydb")

from typer.testing import CliRunner  # noqa: E402

from carmnav import xray  # noqa: E402
from carmnav.cli import app  # noqa: E402
from carmnav.ct import save_labels, save_volume, write_label_table  # noqa: E402
from carmnav.drr import ncc, render  # noqa: E402
from carmnav.geometry import Projector, SourcePose, transform_from_source_pose  # noqa: E402
from carmnav.io import read_xray  # noqa: E402
from carmnav.xray._output import physics_model  # noqa: E402

POSE = "0,-400,0,90,0,90"  # source posterior, beam along +y (PA), in the CT frame
runner = CliRunner()


def _projector(size=(48, 48), spacing=4.0):
    x, y, z, a, b, g = (float(v) for v in POSE.split(","))
    t = transform_from_source_pose(SourcePose(x, y, z, *np.radians([a, b, g])))
    return Projector(1000.0, size, (spacing, spacing), tracker_from_source=t)


@pytest.fixture(scope="module")
def materials(phantom_coarse):
    return xray.decompose(phantom_coarse.volume)


def test_physics_log_image_follows_the_drr_and_bone_is_harder(phantom_coarse, materials):
    proj = _projector()
    res = xray.simulate_physics(materials, np.eye(4), proj, xray.PhysicsModel(scatter=None, noise=False))
    li = render(phantom_coarse.volume, np.eye(4), proj)
    assert ncc(res.log, li) > 0.97
    # the mass integrals add up to the density integral of the whole CT
    rho_vol = xray.decompose(phantom_coarse.volume, materials=("air", "soft_tissue", "bone"))
    total = sum(res.mass_g_per_cm2.values())
    np.testing.assert_allclose(total, sum(xray.mass_line_integrals(rho_vol, np.eye(4), proj).values()), rtol=1e-5)
    # scatter and noise lower the contrast, never raise the reading below zero
    full = xray.simulate_physics(materials, np.eye(4), proj, xray.PhysicsModel(), rng=1)
    assert np.all(full.intensity >= 0) and float(full.log.max()) < float(res.log.max())


def test_a_titanium_implant_darkens_its_label(phantom_coarse):
    lab = phantom_coarse.labels
    proj = _projector()
    model = xray.PhysicsModel(scatter=None, noise=False)
    plain = xray.simulate_physics(phantom_coarse.volume, np.eye(4), proj, model)
    ti = xray.simulate_physics(phantom_coarse.volume, np.eye(4), proj, model,
                               label_materials={"titanium": ["vertebrae_L3"]}, labels=lab)
    assert "titanium" in ti.mass_g_per_cm2
    shadow = ti.mass_g_per_cm2["titanium"] > 0
    assert shadow.any()
    assert float(np.mean(ti.log[shadow] - plain.log[shadow])) > 1.0
    np.testing.assert_allclose(ti.log[~shadow], plain.log[~shadow], atol=1e-4)


@pytest.fixture(scope="module")
def ct_dir(tmp_path_factory, phantom_coarse):
    d = tmp_path_factory.mktemp("xray_cli")
    save_volume(phantom_coarse.volume, d / "ct.nii.gz")
    save_labels(phantom_coarse.labels, d / "labels.nii.gz")
    write_label_table(phantom_coarse.labels.names, d / "labels.csv")
    return d


def test_cli_physics_writes_intensity_and_log_with_sidecars(ct_dir, tmp_path):
    out = tmp_path / "xr.npy"
    res = runner.invoke(app, ["drr", str(ct_dir / "ct.nii.gz"), "--source-pose", POSE, "--size", "48",
                              "--spacing-mm", "4", "--physics", "--kvp", "90", "--no-noise", "--out", str(out)])
    assert res.exit_code == 0, res.output
    xr_i, xr_l = read_xray(tmp_path / "xr.json"), read_xray(tmp_path / "xr_log.json")
    assert xr_i.values == "intensity" and xr_l.values == "line_integral"
    np.testing.assert_allclose(xr_i.projector.tracker_from_source, _projector().tracker_from_source, atol=1e-12)
    ref = xray.simulate_physics(xray.decompose(_reloaded(ct_dir)), np.eye(4), _projector(),
                                physics_model(kvp=90.0, filter_mm_al=3.0, noise=False))
    np.testing.assert_allclose(xr_l.image, ref.log, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(xr_i.image, ref.intensity, rtol=1e-4)


def _reloaded(ct_dir):
    from carmnav.ct import load_volume

    return load_volume(ct_dir / "ct.nii.gz")


@pytest.mark.parametrize(("args", "message"), [
    (["--kvp", "10"], "outside the spectrum model's range"),
    (["--detector", "cmos"], "unknown detector"),
    (["--label-material", "vertebrae_L3=unobtainium"], "unknown material"),
    (["--label-material", "vertebrae_L3"], "LABEL=MATERIAL"),
    (["--xray"], "--physics makes its own X-ray"),
    (["--anode-angle-deg", "0"], "anode angle"),
])
def test_cli_physics_bad_input_is_one_line_exit_2(ct_dir, tmp_path, args, message, capsys):
    from carmnav.cli._main import main

    argv = ["drr", str(ct_dir / "ct.nii.gz"), "--source-pose", POSE, "--size", "16", "--physics", *args,
            "--out", str(tmp_path / "x.png")]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error: ") and message in lines[0]
    assert not (tmp_path / "x.png").exists()


def test_cli_physics_bad_kvp_in_a_process(ct_dir, tmp_path):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "carmnav", "drr", str(ct_dir / "ct.nii.gz"), "--source-pose", POSE, "--physics",
           "--kvp", "500", "--out", str(tmp_path / "x.png")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.startswith("carmnav: error: kVp 500") and "Traceback" not in p.stderr


def test_simulate_xray_physics_packs_a_simulated_xray(materials):
    from carmnav.drr import SimulatedXRay

    det = xray.get_detector("csi").with_options(blur_sigma_mm=0.0)
    model = xray.PhysicsModel(detector=det, scatter=None, noise=False)
    sim = xray.simulate_xray_physics(materials, np.eye(4), _projector(), model)
    assert isinstance(sim, SimulatedXRay)
    np.testing.assert_allclose(sim.log, sim.line_integral, atol=1e-5)  # noise-free, no scatter, no blur
    noisy = xray.simulate_xray_physics(materials, np.eye(4), _projector(), xray.PhysicsModel(), rng=0)
    assert float(np.abs(noisy.log - noisy.line_integral).mean()) > 1e-3  # scatter and noise are in the log image
    assert noisy.i_flat == pytest.approx(float(sim.i_flat) * xray.ScatterModel().grid_primary, rel=1e-3)
