"""Fuzz: corrupted and truncated volume files give an InputError subclass, never another exception (or a crash).

Valid seed files of each format are mutated (truncation, byte flips, overwrites, insertions, deletions, digits
and signs in the text headers), mostly inside the header where the parsers are. The MetaImage regression cases
below once crashed the interpreter inside ITK (segmentation fault) or asked it to allocate terabytes.
"""

import gzip

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from carmnav.ct import Volume, load_volume, save_volume
from carmnav.errors import InputError, VolumeFileError

FORMATS = [".nii.gz", ".nii.gz-inner", ".nii", ".mha", ".nrrd"]
FUZZ = settings(max_examples=70, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])

mutation = st.tuples(
    st.sampled_from(["truncate", "flip", "overwrite", "insert", "delete", "text"]),
    st.floats(0, 1, exclude_max=True),  # position (fraction of the header, or of the file)
    st.booleans(),  # inside the header?
    st.binary(min_size=1, max_size=8),
    st.sampled_from([b"9", b"0", b"-", b" ", b"\n", b".", b"e", b"99999", b"-1", b"nan"]),
)


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    d = tmp_path_factory.mktemp("seeds")
    a = np.array([[0.7, 0.1, 0, -20], [-0.1, 0.7, 0.2, 10], [0, -0.2, 2.0, 5], [0, 0, 0, 1.0]])
    vol = Volume(np.random.default_rng(0).integers(-1000, 1000, (6, 5, 4)).astype(np.float32), a)
    out = {}
    for sfx in (".nii.gz", ".nii", ".mha", ".nrrd"):
        data = save_volume(vol, d / f"seed{sfx}").read_bytes()
        assert load_volume(d / f"seed{sfx}").shape == (6, 5, 4)
        out[sfx] = data
    out[".nii.gz-inner"] = gzip.decompress(out[".nii.gz"])
    return out, d


def _header_length(fmt, data):
    if fmt.startswith(".nii.gz") and fmt != ".nii.gz-inner":
        return len(data)
    if "nii" in fmt:
        return 352
    if fmt == ".dcm":
        return len(data)
    if fmt == ".nrrd":
        return data.find(b"\n\n") + 2
    return data.find(b"LOCAL") + 6


def _mutate(fmt, data, ops):
    b = bytearray(data)
    hdr = _header_length(fmt, data)
    for op, frac, in_header, blob, text in ops:
        if not b:
            break
        pos = int(frac * (min(hdr, len(b)) if in_header else len(b)))
        if op == "truncate":
            b = b[:pos]
        elif op == "flip":
            b[pos] ^= blob[0] | 1
        elif op == "overwrite":
            b[pos:pos + len(blob)] = blob
        elif op == "insert":
            b[pos:pos] = blob
        elif op == "delete":
            del b[pos:pos + len(blob)]
        else:
            b[pos:pos + 1] = text
    out = bytes(b)
    return gzip.compress(out) if fmt == ".nii.gz-inner" else out


@pytest.mark.parametrize("fmt", FORMATS)
@FUZZ
@given(ops=st.lists(mutation, min_size=1, max_size=4))
def test_corrupt_volume_files_raise_input_errors(seeds, fmt, ops):
    data, folder = seeds
    path = folder / ("fuzz" + fmt.replace("-inner", ""))
    path.write_bytes(_mutate(fmt, data[fmt], ops))
    try:
        vol = load_volume(path)
    except InputError as e:
        assert "\n" not in str(e)
        return
    # Whatever loads must be a valid volume.
    assert vol.hu.ndim == 3 and np.all(np.isfinite(vol.hu)) and np.all(np.isfinite(vol.ct_from_voxel))


@pytest.mark.parametrize(
    "old, new",
    [
        (b"NDims = 3", b"NDims =-3"),  # crashed ITK (SIGSEGV)
        (b"NDims = 3", b"NDims = 0"),
        (b"NDims = 3", b"NDims = x"),
        (b"DimSize = 6 5 4", b"DimSize = 60000 50000 40000"),  # 240 TB of voxels announced
        (b"DimSize = 6 5 4", b"DimSize = 6 -5 4"),
        (b"DimSize = 6 5 4", b"DimSize = 6 5"),
        (b"DimSize = 6 5 4", b"DimSize = 6 5 5"),  # one slice more than the file holds
        (b"ElementType = MET_SHORT", b"ElementType = MET_DOUBLE"),
        (b"ElementType = MET_SHORT", b"ElementType = MET_BOGUS"),
        (b"ElementDataFile = LOCAL", b"ElementData = LOCAL"),
    ],
)
def test_corrupt_metaimage_headers(seeds, old, new):
    data, folder = seeds
    assert old in data[".mha"]
    path = folder / "bad.mha"
    path.write_bytes(data[".mha"].replace(old, new, 1))
    with pytest.raises(VolumeFileError) as err:
        load_volume(path)
    assert "bad.mha" in str(err.value) and "\n" not in str(err.value)


def test_compressed_metaimage_still_reads(seeds, tmp_path):
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(np.arange(4 * 5 * 6, dtype=np.int16).reshape(4, 5, 6))
    path = tmp_path / "z.mha"
    sitk.WriteImage(img, str(path), useCompression=True)
    assert b"CompressedData = True" in path.read_bytes()[:1000]
    np.testing.assert_array_equal(load_volume(path).hu, np.arange(120).reshape(4, 5, 6).transpose(2, 1, 0))


@pytest.fixture(scope="module")
def dicom_seed(tmp_path_factory):
    from ct_helpers import write_dicom_series

    d = tmp_path_factory.mktemp("dicom")
    a = np.diag([0.8, 0.9, 2.0, 1.0])
    write_dicom_series(d / "seed", np.random.default_rng(1).integers(-1000, 1000, (6, 5, 4)).astype(np.int16), a)
    files = sorted((d / "seed").iterdir())
    return d, [(f.name, f.read_bytes()) for f in files]


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(victim=st.integers(0, 3), ops=st.lists(mutation, min_size=1, max_size=3))
def test_corrupt_dicom_slices_raise_input_errors(dicom_seed, victim, ops):
    import shutil

    d, files = dicom_seed
    case = d / "case"
    shutil.rmtree(case, ignore_errors=True)
    case.mkdir()
    for i, (name, data) in enumerate(files):
        # DICOM headers are long; mutate the first 1200 bytes (preamble, meta and image attributes) mostly.
        (case / name).write_bytes(_mutate(".dcm", data[:1200], ops) + data[1200:] if i == victim else data)
    try:
        vol = load_volume(case)
    except InputError as e:
        assert "\n" not in str(e)
        return
    assert vol.hu.ndim == 3 and np.all(np.isfinite(vol.hu))


@pytest.fixture(scope="module")
def ply_seeds(tmp_path_factory):
    from carmnav.ct import Mesh, write_ply

    d = tmp_path_factory.mktemp("ply")
    v = np.random.default_rng(2).normal(size=(6, 3))
    mesh = Mesh(v, np.array([[0, 1, 2], [2, 3, 4], [4, 5, 0]]), np.full((6, 3), 7, np.uint8))
    write_ply(mesh, d / "seed.ply")
    ascii_ply = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    return d, {"binary": (d / "seed.ply").read_bytes(), "ascii": ascii_ply.encode()}


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(kind=st.sampled_from(["binary", "ascii"]), ops=st.lists(mutation, min_size=1, max_size=4))
def test_corrupt_ply_files_raise_input_errors(ply_seeds, kind, ops):
    from carmnav.ct import read_ply

    d, seeds = ply_seeds
    data = seeds[kind]
    path = d / "fuzz.ply"
    path.write_bytes(_mutate(".dcm", data, ops))  # whole-file positions
    try:
        mesh = read_ply(path)
    except InputError as e:
        assert "\n" not in str(e)
        return
    assert mesh.vertices.shape[1] == 3 and np.all(np.isfinite(mesh.vertices))
    assert mesh.faces.size == 0 or (mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices))
