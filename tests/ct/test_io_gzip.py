"""The streamed .nii.gz reader of ``load_volume`` (``carmnav.ct._io._read_nifti_gz_float32``).

It inflates the gzip stream chunk by chunk in a worker thread into the final float32 array. The oracle is
nibabel's own reader (``np.asanyarray(nib.load(p).dataobj)`` cast to float32, and ``nib.load(p).affine``) on
files nibabel or the standard library wrote: data types, byte orders, scaling, odd sizes, chunk boundaries inside
a voxel, multi-member streams, extensions, NIfTI-2; and damaged files give one-line errors naming the file.
"""

import gzip
import io as pyio
import subprocess
import sys

import nibabel as nib
import numpy as np
import pytest

import carmnav.ct._io as ctio
from carmnav.ct import load_volume
from carmnav.errors import VolumeFileError

AFFINE = np.array([[-0.7, 0.05, 0.0, 120.0], [0.0, 0.8, 0.1, -30.0], [0.02, 0.0, 2.5, 15.0], [0, 0, 0, 1.0]])


@pytest.fixture(params=["isal", "stdlib"])
def decompressor(request, monkeypatch):
    """Each test runs with ISA-L's reader and with the standard library's gzip (what runs without ``isal``)."""
    if request.param == "stdlib":
        monkeypatch.setattr(ctio, "_isal_decompress", None)
    else:
        assert ctio._IsalGzipReader is not None, "the isal package is a dependency of carmnav"
    return request.param


def _nibabel_reference(path):
    img = nib.load(str(path))
    return np.asanyarray(img.dataobj).astype(np.float32), np.asarray(img.affine)


def _assert_as_nibabel(path):
    vol = load_volume(path)
    ref, affine = _nibabel_reference(path)
    ref = ref.reshape(ref.shape[:3])
    assert vol.hu.dtype == np.float32 and vol.hu.shape == ref.shape
    np.testing.assert_array_equal(vol.hu, ref)
    np.testing.assert_array_equal(vol.ct_from_voxel, affine)
    return vol


def _save(path, data, *, slope=None, inter=None, cls=nib.Nifti1Image, extension=None):
    img = cls(data, AFFINE)
    if slope is not None:
        img.header.set_slope_inter(slope, inter)
    if extension is not None:
        img.header.extensions.append(nib.nifti1.Nifti1Extension("comment", extension))
    nib.save(img, str(path))
    return path


RNG = np.random.default_rng(10)
CASES = {
    "int16": RNG.integers(-1024, 3071, (17, 13, 11)).astype(np.int16),
    "int16 big-endian": RNG.integers(-1024, 3071, (9, 8, 7)).astype(">i2"),
    "uint8": RNG.integers(0, 255, (5, 6, 7)).astype(np.uint8),
    "int32": RNG.integers(-2**30, 2**30, (6, 5, 3)).astype(np.int32),
    "float32": RNG.normal(0, 500, (7, 7, 7)).astype(np.float32),
    "float64": RNG.normal(0, 500, (4, 5, 6)),
    "one slice": RNG.integers(-1000, 1000, (9, 7, 1)).astype(np.int16),
    "4D, one volume": RNG.integers(-1000, 1000, (6, 5, 4, 1)).astype(np.int16),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_values_and_affine_are_nibabels(tmp_path, decompressor, kind):
    data = CASES[kind]
    p = _save(tmp_path / "ct.nii.gz", data)
    vol = _assert_as_nibabel(p)
    np.testing.assert_array_equal(vol.hu, data.reshape(data.shape[:3]).astype(np.float32))  # unscaled: the values
    # the same file uncompressed goes through nibabel's memory map: the same volume
    q = _save(tmp_path / "ct.nii", data)
    np.testing.assert_array_equal(load_volume(q).hu, vol.hu)


@pytest.mark.parametrize("slope, inter", [(2.0, -1024.0), (1.0, -1024.0), (0.5, 0.25), (1.5e-3, 7.0)])
def test_scaled_data_is_scaled_as_nibabel_scales_it(tmp_path, decompressor, slope, inter):
    """Integer slopes and intercepts take the exact float32 path; others nibabel's own float64 scaling."""
    data = RNG.integers(0, 4095, (11, 10, 9)).astype(np.int16)
    p = _save(tmp_path / "ct.nii.gz", data, slope=slope, inter=inter)
    vol = _assert_as_nibabel(p)
    np.testing.assert_allclose(vol.hu, (data * slope + inter).astype(np.float32), rtol=1e-6)


@pytest.mark.parametrize("chunk", [2, 6, 998, 1001, 4096])
def test_chunk_boundaries_anywhere(tmp_path, decompressor, monkeypatch, chunk):
    """Chunks of any size (rounded down to whole voxels of the file's type), also with an odd voxel count."""
    monkeypatch.setattr(ctio, "_GZ_CHUNK_BYTES", chunk)
    for dtype in (np.int16, np.float64):
        data = RNG.normal(0, 300, (13, 11, 7)).astype(dtype)
        _assert_as_nibabel(_save(tmp_path / f"odd_{np.dtype(dtype).name}.nii.gz", data))


def test_header_extensions_and_nifti2(tmp_path, decompressor):
    data = RNG.integers(-1000, 2000, (8, 9, 10)).astype(np.int16)
    p = _save(tmp_path / "ext.nii.gz", data, extension=b"x" * 5000)  # the data starts after the extension
    assert nib.load(str(p)).dataobj.offset > 5000
    _assert_as_nibabel(p)
    _assert_as_nibabel(_save(tmp_path / "two.nii.gz", data, cls=nib.Nifti2Image))


def test_multi_member_stream_and_trailing_bytes(tmp_path, decompressor):
    """A stream cut into gzip members at an odd byte (as pigz or bgzip may write) and decompressed bytes after the
    voxel data both read as the voxels; the members' checksums are still checked."""
    data = RNG.integers(-1000, 2000, (10, 9, 8)).astype(np.int16)
    raw = _save(tmp_path / "plain.nii", data).read_bytes()
    cut = 352 + 2 * 77 + 1  # inside a voxel
    members = tmp_path / "members.nii.gz"
    members.write_bytes(gzip.compress(raw[:cut]) + gzip.compress(raw[cut:]))
    np.testing.assert_array_equal(load_volume(members).hu, data.astype(np.float32))
    trailing = tmp_path / "trailing.nii.gz"
    trailing.write_bytes(gzip.compress(raw + b"\0" * 1000))
    np.testing.assert_array_equal(load_volume(trailing).hu, data.astype(np.float32))
    bad = bytearray(members.read_bytes())
    first_len = len(gzip.compress(raw[:cut]))
    bad[first_len - 6] ^= 0xFF  # the CRC-32 of the first member
    damaged = tmp_path / "crc.nii.gz"
    damaged.write_bytes(bytes(bad))
    with pytest.raises(VolumeFileError, match="damaged or truncated"):
        load_volume(damaged)


def _one_line_naming(path, exc_info):
    msg = str(exc_info.value)
    assert path.name in msg and "\n" not in msg and len(msg) < 400, msg
    return msg


def test_truncated_or_corrupt_stream_is_a_clear_error(tmp_path, decompressor, monkeypatch):
    monkeypatch.setattr(ctio, "_GZ_CHUNK_BYTES", 4096)  # so that cuts fall inside every stage of the pipeline
    data = RNG.integers(-1000, 2000, (40, 30, 20)).astype(np.int16)
    good = _save(tmp_path / "good.nii.gz", data).read_bytes()
    for n in (3, 100, len(good) // 3, len(good) // 2, len(good) - 9, len(good) - 4, len(good) - 1):
        p = tmp_path / f"cut{n}.nii.gz"
        p.write_bytes(good[:n])
        with pytest.raises(VolumeFileError) as err:
            load_volume(p)
        _one_line_naming(p, err)
    flipped = bytearray(good)
    for i in range(len(good) // 2, len(good) // 2 + 40):
        flipped[i] ^= 0x5A
    p = tmp_path / "flipped.nii.gz"
    p.write_bytes(bytes(flipped))
    with pytest.raises(VolumeFileError) as err:
        load_volume(p)
    assert "damaged or truncated" in _one_line_naming(p, err)


def test_intact_gzip_of_too_few_voxels(tmp_path, decompressor):
    """A valid stream whose voxels end before the header's shape does: the bytes needed and held, named."""
    data = RNG.integers(-1000, 2000, (12, 10, 8)).astype(np.int16)
    raw = _save(tmp_path / "plain.nii", data).read_bytes()
    p = tmp_path / "short.nii.gz"
    p.write_bytes(gzip.compress(raw[:-101]))
    with pytest.raises(VolumeFileError) as err:
        load_volume(p)
    msg = _one_line_naming(p, err)
    assert f"needs {len(raw)} bytes" in msg and f"the file holds {len(raw) - 101}" in msg


def test_header_announcing_more_than_the_stream_can_hold_allocates_nothing(tmp_path, decompressor, monkeypatch):
    """Deflate expands at most about 1032:1, so a header announcing more voxels than that is refused before any
    array is made (a corrupt dim field must not make the loader ask for terabytes)."""
    img = nib.Nifti1Image(np.zeros((4, 4, 4), np.int16), np.eye(4))
    img.header["dim"][1:4] = [4000, 4000, 4000]  # 128 GB of int16 from a file of a few hundred bytes
    p = tmp_path / "huge.nii.gz"
    p.write_bytes(gzip.compress(img.header.binaryblock + b"\0" * 4 + bytes(128)))

    def no_alloc(*a, **k):
        raise AssertionError("allocated an array for a header the file cannot fill")

    monkeypatch.setattr(ctio, "empty", no_alloc)
    with pytest.raises(VolumeFileError) as err:
        load_volume(p)
    assert "can hold at most" in _one_line_naming(p, err)


def test_not_nifti_inside_a_valid_gzip(tmp_path, decompressor):
    for name, payload in [("text.nii.gz", b"hello world" * 50), ("tiny.nii.gz", b"\x5c\x01"),
                          ("empty.nii.gz", b"")]:
        p = tmp_path / name
        p.write_bytes(gzip.compress(payload))
        with pytest.raises(VolumeFileError) as err:
            load_volume(p)
        _one_line_naming(p, err)


def test_bad_gzip_at_the_command_line_is_one_line_exit_2(tmp_path):
    data = RNG.integers(-1000, 2000, (30, 30, 20)).astype(np.int16)
    good = _save(tmp_path / "good.nii.gz", data).read_bytes()
    p = tmp_path / "cut.nii.gz"
    p.write_bytes(good[: len(good) // 2])
    res = subprocess.run([sys.executable, "-m", "carmnav", "drr", str(p), "--source-pose", "0,-600,0,90,0,90",
                          "--size", "16", "--out", str(tmp_path / "x.npy")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carmnav: error:") and "cut.nii.gz" in lines[0], res.stderr
    assert not (tmp_path / "x.npy").exists()


PEAK = r"""
import sys
import nibabel.volumeutils  # imported by the loader: its memory is not the load's
import numpy as np
import carmnav.ct._io as ctio
from carmnav.ct import load_volume

def peak_bytes():  # this process's peak resident set (VmHWM: of this program, not of the parent it forked from)
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))

ctio._GZ_CHUNK_BYTES = 1 << 20
before = peak_bytes()
vol = load_volume(sys.argv[1])
print(peak_bytes() - before, vol.hu.nbytes, float(vol.hu[3, 4, 5]))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the peak memory from /proc/self/status")
def test_the_whole_decompressed_stream_is_never_in_memory(tmp_path):
    """Peak memory of a load: the float32 volume and three 1 MB chunks, not also the file's int16 voxels (nor
    the compressed file). 512 x 512 x 96 int16: 50 MB in the file's type, 100 MB as float32."""
    data = np.full((512, 512, 96), -1000, np.int16)
    data[100:400, 120:380, 10:90] = 40
    data[3, 4, 5] = 1234
    p = tmp_path / "big.nii.gz"
    raw = pyio.BytesIO()
    img = nib.Nifti1Image(data, AFFINE)
    img.header.set_data_offset(352)  # as nibabel writes it
    raw.write(img.header.binaryblock + b"\0" * 4)
    raw.write(data.tobytes(order="F"))
    p.write_bytes(gzip.compress(raw.getvalue(), compresslevel=1))
    res = subprocess.run([sys.executable, "-c", PEAK, str(p)], capture_output=True, text=True, timeout=120,
                         check=True)
    grown, nbytes, value = res.stdout.split()
    assert float(value) == 1234.0
    assert int(nbytes) == data.size * 4
    # growth of the peak resident set: the float32 array (100 MB) plus a few MB of buffers and allocator slack;
    # holding the int16 stream as well would add 50 MB
    assert int(grown) < int(nbytes) + 25e6, (int(grown) / 1e6, int(nbytes) / 1e6)


def test_loads_on_several_threads_at_once(tmp_path, monkeypatch):
    """Each load has its own inflating worker: four threads loading four files at once each get their own."""
    from concurrent.futures import ThreadPoolExecutor

    monkeypatch.setattr(ctio, "_GZ_CHUNK_BYTES", 4096)  # many chunks, so that the loads interleave
    files = {}
    for i in range(4):
        data = RNG.integers(-1000, 2000, (30 + i, 20, 10)).astype(np.int16)
        files[_save(tmp_path / f"ct{i}.nii.gz", data)] = data
    with ThreadPoolExecutor(4) as pool:
        volumes = list(pool.map(load_volume, files))
    for vol, data in zip(volumes, files.values(), strict=True):
        np.testing.assert_array_equal(vol.hu, data.astype(np.float32))
