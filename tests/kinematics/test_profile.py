"""Device profiles: bundled data, validation with clear errors, frozen model."""

import tomllib
from importlib import resources

import numpy as np
import pytest

from carmnav.errors import InputError
from carmnav.kinematics import DeviceError, device_from_dict, list_devices, load_device, random_configuration


def _raw(name="arcadis-varic"):
    return tomllib.loads((resources.files("carmnav.kinematics") / "devices" / f"{name}.toml").read_text())


def test_bundled_profiles():
    assert {"arcadis-varic", "generic-isocentric"} <= set(list_devices())
    d = load_device("arcadis-varic")
    assert d.a1_mm == pytest.approx(1160.8982) and d.a2_mm == pytest.approx(102.9889)
    assert d.sdd_mm == 968.0 and not d.isocentric
    assert "limits" in d.unverified and "a4_mm" in d.unverified
    g = load_device("generic-isocentric")
    assert g.isocentric
    for dev in (d, g):
        assert dev.within_limits(dev.home)
        assert np.hypot(*dev.column_offset_mm[:2]) > 0


def test_model_is_read_only():
    d = load_device("arcadis-varic")
    with pytest.raises(ValueError):
        d.lower[0] = 1.0
    with pytest.raises(AttributeError):
        d.a1_mm = 3.0


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda t: t["links"].pop("a2_mm"), "missing 'a2_mm'"),
        (lambda t: t["links"].__setitem__("a3_mm", -1.0), "a3_mm must be >= 0"),
        (lambda t: t["links"].__setitem__("a1_mm", 0.0), "a1_mm and a4_mm must be > 0"),
        (lambda t: t["links"].__setitem__("column_offset_mm", [0.0, 0.0, 900.0]), "Jacobian columns"),
        (lambda t: t["limits"].__setitem__("lift_mm", [10.0, 0.0]), "lower 10.0 is above upper"),
        (lambda t: t["limits"].pop("orbital_deg"), "missing 'orbital_deg'"),
        (lambda t: t["imager"].__setitem__("sdd_mm", -5.0), "sdd_mm must be > 0"),
        (lambda t: t["home"].__setitem__("lift_mm", 9999.0), "outside the joint limits"),
        (lambda t: t["home"].__setitem__("elbow_deg", 1.0), "unknown joint"),
        (lambda t: t["links"].__setitem__("a4_mm", "long"), "must be a number"),
    ],
)
def test_validation_errors(edit, match):
    t = _raw()
    edit(t)
    with pytest.raises(DeviceError, match=match):
        device_from_dict(t, "test")


def test_unknown_device_and_bad_toml(tmp_path):
    with pytest.raises(InputError, match="unknown device"):
        load_device("no-such-carm")
    p = tmp_path / "bad.toml"
    p.write_text("[links\n")
    with pytest.raises(DeviceError, match="not valid TOML"):
        load_device(p)
    with pytest.raises(DeviceError, match="not found"):
        load_device(tmp_path / "missing.toml")


def test_random_configuration_inside_limits():
    d = load_device("arcadis-varic")
    q = random_configuration(d, 3, n=1000)
    assert q.shape == (1000, 8) and np.all(d.within_limits(q))
    assert np.all(np.ptp(q, axis=0) > 0.9 * (d.upper - d.lower))
