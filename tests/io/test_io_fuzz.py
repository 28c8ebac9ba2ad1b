"""Fuzz: corrupted JSON, transform and X-ray files, and arbitrary JSON values in their fields, give FormatError
(an InputError) or a valid result, never another exception."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from carmnav.errors import InputError
from carmnav.geometry import Projector, from_rotvec
from carmnav.io import read_json, read_transform, read_xray, write_transform, write_xray

FUZZ = settings(max_examples=80, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=20,
)
byte_edit = st.tuples(st.sampled_from(["truncate", "overwrite", "insert", "delete"]), st.floats(0, 1, exclude_max=True),
                      st.binary(min_size=1, max_size=6))


def _edit(data, ops):
    b = bytearray(data)
    for op, frac, blob in ops:
        pos = int(frac * len(b)) if b else 0
        if op == "truncate":
            b = b[:pos]
        elif op == "overwrite":
            b[pos:pos + len(blob)] = blob
        elif op == "insert":
            b[pos:pos] = blob
        else:
            del b[pos:pos + len(blob)]
    return bytes(b)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("iofuzz")
    pose = from_rotvec([0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    write_transform(d / "t.json", pose, "ct", "tracker")
    proj = Projector(1000.0, (3, 4), (0.5, 0.5), tracker_from_source=pose)
    write_xray(d / "x.json", np.arange(12, dtype=np.float32).reshape(3, 4), proj)
    return d, (d / "t.json").read_bytes(), (d / "x.json").read_bytes(), (d / "x.npy").read_bytes()


def _expect_input_error_or_result(call):
    try:
        return call()
    except InputError as e:
        assert "\n" not in str(e)
        return None


@FUZZ
@given(ops=st.lists(byte_edit, min_size=1, max_size=4))
def test_corrupt_transform_bytes(files, ops):
    d, t_bytes, _, _ = files
    p = d / "t_fuzz.json"
    p.write_bytes(_edit(t_bytes, ops))
    _expect_input_error_or_result(lambda: read_json(p))
    m = _expect_input_error_or_result(lambda: read_transform(p))
    if m is not None:
        assert m.shape == (4, 4) and np.all(np.isfinite(m))


@FUZZ
@given(value=json_values, key=st.sampled_from(["matrix", "from", "to", "version"]))
def test_arbitrary_transform_fields(files, value, key):
    d, t_bytes, _, _ = files
    data = json.loads(t_bytes) | {key: value}
    p = d / "t_field.json"
    p.write_text(json.dumps(data))
    _expect_input_error_or_result(lambda: read_transform(p, expect_from="ct", expect_to="tracker"))


@FUZZ
@given(json_ops=st.lists(byte_edit, max_size=3), npy_ops=st.lists(byte_edit, max_size=3))
def test_corrupt_xray_bytes(files, json_ops, npy_ops):
    d, _, x_json, x_npy = files
    sub = d / "xb"
    sub.mkdir(exist_ok=True)
    (sub / "x.json").write_bytes(_edit(x_json, json_ops))
    (sub / "x.npy").write_bytes(_edit(x_npy, npy_ops))
    xr = _expect_input_error_or_result(lambda: read_xray(sub / "x.json"))
    if xr is not None:
        assert xr.image.shape == xr.projector.size_px and np.all(np.isfinite(xr.image))


@FUZZ
@given(value=json_values, key=st.sampled_from(["image", "values", "tracker_from_source", "sdd_mm", "size_px",
                                               "pixel_spacing_mm", "principal_point_px"]))
def test_arbitrary_xray_fields(files, value, key):
    d, _, x_json, _ = files
    data = json.loads(x_json) | {key: value}
    p = d / "x_field.json"
    p.write_text(json.dumps(data))
    _expect_input_error_or_result(lambda: read_xray(p))


@FUZZ
@given(text=st.text(max_size=40) | json_values.map(json.dumps))
def test_arbitrary_json_text(files, text):
    d = files[0]
    p = d / "any.json"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))  # lone surrogates give invalid UTF-8, to be rejected
    data = _expect_input_error_or_result(lambda: read_json(p))
    if data is not None:
        assert isinstance(data, dict) and data["version"] == 1
