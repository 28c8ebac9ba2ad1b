"""Versioned JSON, transform files and X-ray files: round trips and bad input."""

import json

import numpy as np
import pytest

from carmnav.ct import atomic_write
from carmnav.errors import FormatError, InputError
from carmnav.geometry import Projector, from_rotvec
from carmnav.io import (
    XRay,
    read_image,
    read_json,
    read_transform,
    read_xray,
    to_jsonable,
    write_image,
    write_json,
    write_transform,
    write_xray,
)

POSE = from_rotvec([0.1, -0.4, 0.2], [100.0, -50.0, 900.0])


def _one_line(exc_info):
    msg = str(exc_info.value)
    assert "\n" not in msg and isinstance(exc_info.value, InputError), msg
    return msg


# --- versioned JSON ----------------------------------------------------------------------------------------
def test_json_round_trip_and_numpy_conversion(tmp_path):
    data = {"a": np.float32(1.5), "b": np.arange(3), "c": {"d": np.bool_(True), "e": [np.int64(2), np.nan]},
            "f": tmp_path / "x", "version": 7}
    path = write_json(tmp_path / "out.json", data)
    text = path.read_text()
    assert text.lstrip().startswith('{\n  "version": 1')  # version first, and always 1
    back = read_json(path)
    assert back == {"version": 1, "a": 1.5, "b": [0, 1, 2], "c": {"d": True, "e": [2, None]}, "f": str(tmp_path / "x")}
    assert to_jsonable((np.float64(np.inf),)) == [None]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    path = write_json(tmp_path / "plan.json", {"x": 1})

    def failing(p):
        p.write_text("partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(path, failing)
    assert read_json(path)["x"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]  # no temporary file left


@pytest.mark.parametrize(
    "content, match",
    [
        (b"{not json", "not valid JSON"),
        (b"[1, 2, 3]", "JSON object"),
        (b'{"a": 1}', "version"),
        (b'{"version": 2}', "version"),
        (b'{"version": "1"}', "version"),
        (b'{"version": true}', "version"),
        (b"\xff\xfe{}", "not valid JSON"),
        (b"[" * 100000 + b"]" * 100000, "not valid JSON"),
        (b"", "not valid JSON"),
    ],
)
def test_read_json_bad_content(tmp_path, content, match):
    p = tmp_path / "f.json"
    p.write_bytes(content)
    with pytest.raises(FormatError, match=match) as err:
        read_json(p)
    _one_line(err)


def test_read_json_missing_and_directory(tmp_path):
    with pytest.raises(FormatError, match="not found") as err:
        read_json(tmp_path / "absent.json", "plan")
    _one_line(err)
    with pytest.raises(FormatError) as err:
        read_json(tmp_path)
    _one_line(err)


# --- transform files ---------------------------------------------------------------------------------------
def test_transform_round_trip(tmp_path):
    p = write_transform(tmp_path / "t.json", POSE, "ct", "tracker", note="from registration")
    raw = json.loads(p.read_text())
    assert raw["from"] == "ct" and raw["to"] == "tracker" and raw["note"] == "from registration"
    np.testing.assert_array_equal(read_transform(p, expect_from="ct", expect_to="tracker"), POSE)  # exact in JSON
    with pytest.raises(FormatError, match="expected") as err:
        read_transform(p, expect_from="tracker", expect_to="ct")
    _one_line(err)


@pytest.mark.parametrize(
    "matrix",
    [
        None,
        "eye",
        [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0]],  # ragged
        [[2, 0, 0, 0], [0, 2, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]],  # scaled
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]],  # reflection
        [[1, 0, 0, None], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],  # NaN written as null
        [[1, 0, 0, 10**400], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],  # integer too large for a float
        [[{"a": 1}] * 4] * 4,
    ],
)
def test_bad_transform_matrices(tmp_path, matrix):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"version": 1, "from": "ct", "to": "tracker", "matrix": matrix}))
    with pytest.raises(FormatError) as err:
        read_transform(p)
    assert "t.json" in _one_line(err)


def test_transform_without_matrix(tmp_path):
    p = write_json(tmp_path / "t.json", {"from": "ct"})
    with pytest.raises(FormatError, match="matrix"):
        read_transform(p)


# --- X-ray files -------------------------------------------------------------------------------------------
def _projector(**kw):
    return Projector(1000.0, (6, 8), (0.5, 0.4), tracker_from_source=POSE, **kw)


@pytest.mark.parametrize("image_name", [None, "img.tif", "img.png"])
def test_xray_round_trip(tmp_path, image_name):
    img = np.random.default_rng(0).uniform(0, 5, (6, 8)).astype(np.float32)
    proj = _projector(principal_point_px=(3.2, 2.9))
    path = write_xray(tmp_path / "shot.json", img, proj, image_name=image_name, kvp=80)
    xr = read_xray(path)
    assert isinstance(xr, XRay) and xr.values == "line_integral"
    if image_name == "img.png":  # 8-bit: levels 0 and 255 stand for the sidecar's png_window
        lo, hi = read_json(path)["png_window"]
        np.testing.assert_allclose(lo, np.percentile(img, 0.5), rtol=1e-6)
        np.testing.assert_allclose(hi, np.percentile(img, 99.5), rtol=1e-6)
        # read_xray maps the levels back to values with the window
        np.testing.assert_allclose(xr.image, np.clip(img, lo, hi), atol=(hi - lo) / 510 + 1e-6)
    else:
        np.testing.assert_array_equal(xr.image, img)
    p = xr.projector
    np.testing.assert_array_equal(p.tracker_from_source, POSE)
    assert (p.sdd_mm, p.size_px, p.pixel_spacing_mm, p.principal_point_px) == (1000.0, (6, 8), (0.5, 0.4), (3.2, 2.9))
    assert read_json(path)["kvp"] == 80


def test_xray_default_principal_point_and_intensity(tmp_path):
    line = np.linspace(0, 3, 48).reshape(6, 8)
    intensity = 1000.0 * np.exp(-line)
    path = write_xray(tmp_path / "i.json", intensity, _projector(), values="intensity")
    data = read_json(path)
    del data["principal_point_px"]
    write_json(path, data)
    xr = read_xray(path)
    assert xr.projector.principal_point_px == (3.5, 2.5)
    np.testing.assert_allclose(xr.line_integral(i0=1000.0), line, atol=1e-5)
    np.testing.assert_allclose(xr.line_integral(), line, atol=1e-5)  # I0 = max = 1000 at line 0


@pytest.mark.parametrize(
    "change, match",
    [
        ({"sdd_mm": -1}, "geometry"),
        ({"sdd_mm": "far"}, "geometry"),
        ({"size_px": [6, 9]}, "size_px"),
        ({"size_px": 6}, "geometry"),
        ({"pixel_spacing_mm": [0.5]}, "geometry"),
        ({"principal_point_px": "centre"}, "geometry"),
        ({"tracker_from_source": [[1, 0], [0, 1]]}, "tracker_from_source"),
        ({"values": "raw"}, "values"),
        ({"image": 5}, "image"),
        ({"image": ["a.npy"]}, "image"),
        ({"image": "absent.npy"}, "not found"),
        ({"image": "."}, "image"),
        ({"sdd_mm": None}, "geometry"),
    ],
)
def test_xray_bad_geometry(tmp_path, change, match):
    path = write_xray(tmp_path / "x.json", np.zeros((6, 8)), _projector())
    data = read_json(path) | change
    path.write_text(json.dumps(data))
    with pytest.raises(FormatError, match=match) as err:
        read_xray(path)
    _one_line(err)


def test_xray_missing_keys_and_nan_pixels(tmp_path):
    path = write_xray(tmp_path / "x.json", np.zeros((6, 8)), _projector())
    data = read_json(path)
    write_json(tmp_path / "y.json", {k: v for k, v in data.items() if k not in ("sdd_mm", "size_px")})
    with pytest.raises(FormatError, match="sdd_mm, size_px"):
        read_xray(tmp_path / "y.json")
    img = np.zeros((6, 8))
    img[2, 3] = np.nan
    np.save(tmp_path / "x.npy", img)
    with pytest.raises(FormatError, match="1 NaN"):
        read_xray(path)


def test_read_image_formats_and_errors(tmp_path):
    from PIL import Image

    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 30
    rgb[..., 1] = 60
    rgb[..., 2] = 90
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    np.testing.assert_allclose(read_image(tmp_path / "rgb.png"), 60.0)
    np.save(tmp_path / "cube.npy", np.zeros((2, 3, 4)))
    np.save(tmp_path / "text.npy", np.array([["a", "b"]]))
    np.save(tmp_path / "obj.npy", np.array([[{}, 1]], dtype=object), allow_pickle=True)
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (tmp_path / "img.bmp").write_bytes(b"BM")
    for name, match in [("cube.npy", "2D"), ("text.npy", "numeric"), ("obj.npy", "could not be read"),
                        ("bad.png", "could not be read"), ("img.bmp", "unknown image format"),
                        ("absent.png", "not found")]:
        with pytest.raises(FormatError, match=match) as err:
            read_image(tmp_path / name)
        _one_line(err)
    with pytest.raises(FormatError, match="cannot write"):
        write_image(tmp_path / "x.bmp", np.zeros((2, 2)))


def test_dicom_image_applies_rescale(tmp_path):
    """A DICOM X-ray written with RescaleSlope/Intercept reads back as the float values it stores."""
    pytest.importorskip("pydicom")
    from carmnav.drr._output import write_dicom
    from carmnav.geometry import Projector
    from carmnav.io import read_image

    img = np.linspace(0.0, 6.5, 12 * 10, dtype=np.float32).reshape(12, 10)
    write_dicom(tmp_path / "x.dcm", img, Projector(1000.0, (12, 10), (1.0, 1.0)))
    back = read_image(tmp_path / "x.dcm")
    assert np.allclose(back, img, atol=6.5 / 65535 * 1.01)


def test_png_xray_reads_back_in_the_units_of_its_window(tmp_path):
    """A PNG X-ray written with a body window reads back as values (lo + level / 255 (hi - lo)), not raw levels:
    inside the window within one grey step of the written float image, outside it saturated at the window."""
    from carmnav.geometry import Projector
    from carmnav.io import read_xray, write_xray

    rng = np.random.default_rng(5)
    img = rng.uniform(0.5, 4.0, (24, 32)).astype(np.float32)
    img[0, 0] = 40.0  # a metal bead, outside the window
    proj = Projector(1000.0, (24, 32), (1.0, 1.0))
    js = write_xray(tmp_path / "x.json", img, proj, image_name="x.png", body=img > 0)
    xr = read_xray(js)
    lo, hi = json.loads(js.read_text())["png_window"]
    inside = (img >= lo) & (img <= hi)
    assert np.max(np.abs(xr.image[inside] - img[inside])) <= (hi - lo) / 255 * 0.5 + 1e-6
    assert xr.image[0, 0] == np.float32(hi)
    # a malformed window is a clear format error
    data = json.loads(js.read_text())
    data["png_window"] = [3.0, 1.0]
    js.write_text(json.dumps(data))
    with pytest.raises(FormatError, match="png_window"):
        read_xray(js)
