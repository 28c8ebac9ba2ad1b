"""Read and write CT and label volumes: NIfTI (nibabel), DICOM series, NRRD and MetaImage (SimpleITK).

Every reader returns the array indexed (i, j, k) and ``ct_from_voxel`` in RAS+ mm with the file's full
direction cosines. ITK-based formats are LPS+; they are converted with ``ras_from_lps = diag(-1, -1, 1, 1)``.
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import mmap
import os
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carmnav._atomic import atomic_write
from carmnav._memory import empty
from carmnav.ct._volume import LabelMap, Volume
from carmnav.errors import LabelError, VolumeFileError

__all__ = [
    "RAS_FROM_LPS",
    "load_volume",
    "load_labels",
    "read_label_table",
    "save_volume",
    "save_labels",
    "write_label_table",
    "atomic_write",
]

RAS_FROM_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
_NIFTI = (".nii", ".nii.gz")
_ITK = (".nrrd", ".nhdr", ".mha", ".mhd")


def _suffix(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".nii.gz"):
        return ".nii.gz"
    return path.suffix.lower()


def _read_array(path, float32: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(array (I, J, K), ct_from_voxel RAS+). ``float32``: the values as float32 (NIfTI data is converted in
    slabs by two threads, without a full-size temporary of the file's own type or of nibabel's float64 scaling)."""
    path = Path(path)
    if not path.exists():
        raise VolumeFileError(f"{path}: no such file or directory")
    if path.is_dir():
        return _read_dicom_series(path)
    suffix = _suffix(path)
    if suffix in _NIFTI:
        return _read_nifti(path, float32)
    if suffix in _ITK:
        return _read_itk(path)
    if suffix in (".dcm", ""):
        return _read_dicom_series(path.parent)
    raise VolumeFileError(
        f"{path}: unknown volume format {suffix!r}; use NIfTI (.nii, .nii.gz), NRRD, MetaImage (.mha/.mhd) "
        "or a folder holding one DICOM series"
    )


def _one_line(exc: BaseException) -> str:
    """``Type: message`` of an exception on one line (library messages often span several)."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]


def _itk_message(exc: BaseException) -> str:
    """The useful part of an ITK exception on one line (without the source file, line and object address)."""
    text = " ".join(str(exc).split())
    m = re.search(r"(?:ITK ERROR|itk::ERROR):\s*(?:\w+\(0x[0-9a-fA-F]+\):\s*)?", text)
    if m:
        text = text[m.end():]
    if "[nrrd]" in text:  # NrrdIO stacks its messages; the last one names the problem
        text = "[nrrd]" + text.rsplit("[nrrd]", 1)[1]
    return text.strip()[:200] or "unreadable"


def _nifti_class(raw: bytes):
    import nibabel as nib

    for order in ("<", ">"):
        sizeof_hdr = int(np.frombuffer(raw[:4], dtype=f"{order}i4")[0])
        if sizeof_hdr == 348:
            return nib.Nifti1Image
        if sizeof_hdr == 540:
            return nib.Nifti2Image
    return None


try:
    from isal.igzip import decompress as _isal_decompress
    from isal.igzip_lib import IsalError

    _ISAL_ERRORS: tuple = (IsalError,)
except ImportError:  # optional speed-up: the standard library's gzip does the same, about 2.7x slower
    _isal_decompress, _ISAL_ERRORS = None, ()
try:  # ISA-L's streaming gzip reader (the C reader behind isal.igzip, which inflates without the GIL)
    from isal.isal_zlib import _GzipReader as _IsalGzipReader
except ImportError:
    _IsalGzipReader = None


def _gunzip(data: bytes) -> bytes:
    """The decompressed bytes of a whole gzip stream, CRC and length checked: ISA-L's (the ``isal`` package: 0.57
    s against 1.54 s for the 532-slice chest CT's 279 MB on this machine) when installed, else ``gzip``'s."""
    if _isal_decompress is None:
        return gzip.decompress(data)
    return _isal_decompress(data)


def _read_nifti(path: Path, float32: bool = False):
    """NIfTI-1/2, plain or gzipped. A .gz file read as float32 (``load_volume``) is streamed into the array by
    :func:`_read_nifti_gz_float32`; otherwise (``load_labels``) it is decompressed whole first, so that a truncated
    or corrupt stream (bad CRC, missing trailer) is reported, and the voxel data the header announces is checked
    against the bytes present before any array is allocated. A plain file is memory-mapped by nibabel."""
    import nibabel as nib

    if float32 and path.name.lower().endswith(".gz"):
        return _read_nifti_gz_float32(path)
    try:
        if path.name.lower().endswith(".gz"):
            raw = _gunzip(path.read_bytes())
            have = len(raw)
        else:
            with open(path, "rb") as f:
                raw = f.read(540)
            have = path.stat().st_size
    except (OSError, EOFError, zlib.error, *_ISAL_ERRORS) as e:
        raise VolumeFileError(f"{path}: not a readable NIfTI file, damaged or truncated ({_one_line(e)})") from None
    cls = _nifti_class(raw) if len(raw) >= 348 else None
    if cls is None:
        raise VolumeFileError(f"{path}: not a NIfTI file (no NIfTI-1 or NIfTI-2 header); check the file")
    try:
        if len(raw) == have:  # the whole (decompressed) file is in memory
            img = cls.from_bytes(raw)
        else:
            img = nib.load(str(path))
        header = img.header
        shape = tuple(int(n) for n in header.get_data_shape())
        need = int(header.get_data_offset()) + int(np.prod(shape, dtype=object)) * header.get_data_dtype().itemsize
    except Exception as e:  # nibabel raises assorted errors on corrupt headers
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({_one_line(e)})") from None
    if need > have:
        raise VolumeFileError(
            f"{path}: NIfTI file is truncated or its header is corrupt: data shape {shape} needs {need} bytes, "
            f"the file holds {have}"
        )
    if len(shape) > 3 and all(n == 1 for n in shape[3:]):
        shape = shape[:3]
    if len(shape) != 3:
        raise VolumeFileError(
            f"{path}: not a 3D volume (data shape {shape}); give a single 3D CT, not a 2D image or a series"
        )
    try:
        affine = np.asarray(img.affine, dtype=float)
        if float32:
            return _nifti_float32(img, raw if len(raw) == have else None, shape), affine
        data = np.asanyarray(img.dataobj).reshape(shape)
    except VolumeFileError:
        raise
    except Exception as e:
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({_one_line(e)})") from None
    return np.asarray(data), affine


def _nifti_float32(img, raw: bytes | None, shape) -> np.ndarray:
    """The voxel values of a NIfTI image as a float32 (I, J, K) Fortran-ordered array (NIfTI's own order, so the
    copy streams), the same values as ``np.asanyarray(img.dataobj).astype(np.float32)``.

    The file's values are read from the bytes in memory (``raw``) or nibabel's memory map, without a copy of
    their own type; scaled data (scl_slope / scl_inter as nibabel's ArrayProxy applies them) is scaled slab by slab,
    in float32 where that is exact (integer data, slope and intercept), else with nibabel's own
    ``apply_read_scaling``. Two threads convert slabs of slices (NumPy releases the GIL in the copies).
    """
    from concurrent.futures import ThreadPoolExecutor

    from nibabel.volumeutils import apply_read_scaling

    header = img.header
    proxy = img.dataobj
    slope, inter = np.asanyarray(proxy.slope), np.asanyarray(proxy.inter)  # what nibabel applies (ArrayProxy)
    unscaled = slope == 1.0 and inter == 0.0
    if raw is not None:
        src = np.frombuffer(raw, dtype=header.get_data_dtype(), count=int(np.prod(shape)),
                            offset=int(proxy.offset)).reshape(shape, order="F")
    else:
        src = np.asanyarray(proxy.get_unscaled()).reshape(shape, order="F")  # a memory map
    if not (np.issubdtype(src.dtype, np.number) or src.dtype == bool):
        raise VolumeFileError(f"{img.get_filename() or 'NIfTI file'}: voxel type {src.dtype} is not numeric")
    out = empty(shape, dtype=np.float32, order="F")  # no huge-page advice: see carmnav._memory
    step = max(1, -(-shape[2] // 16))
    exact32 = not unscaled and _float32_scaling_is_exact(src.dtype, float(slope), float(inter))

    def slab(k0: int) -> None:
        part = src[:, :, k0:k0 + step]
        dst = out[:, :, k0:k0 + step]
        if exact32:  # integers times an integer slope plus an integer: exact in float32, no float64 temporary
            np.multiply(part, np.float32(slope), out=dst, casting="unsafe")
            dst += np.float32(inter)
            return
        if not unscaled:  # as ArrayProxy does: the file's values times slope plus inter, in nibabel's dtype
            part = apply_read_scaling(part, slope, inter)
        np.copyto(dst, part, casting="unsafe")

    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        list(pool.map(slab, range(0, shape[2], step)))
    return out


_GZ_CHUNK_BYTES = 16 << 20
"""Decompressed bytes per chunk of :func:`_read_nifti_gz_float32`."""

_GZ_BUFFERS = 6
"""Chunk buffers of :class:`_Inflater`: enough for the inflation to run ahead while nibabel is imported and the
header parsed (about 0.2 s)."""

_GZ_INPUT_BYTES = 8 << 20
"""Compressed bytes ISA-L's reader asks the file for at a time."""

_DEFLATE_MAX_RATIO = 1032
"""Deflate cannot expand its input more than about 1032 times (a run of one byte value coded at the longest
match); a gzip stream of n bytes therefore holds fewer than 1032 n + 1032 * 64 kB decompressed bytes."""

_GZ_ERRORS = (OSError, EOFError, zlib.error, ValueError)


def _gzip_reader(f):
    """A reader of the decompressed stream of the open binary file ``f`` with ``readinto``: ISA-L's C reader
    (``isal.isal_zlib._GzipReader``: it inflates without the GIL) when installed, else the standard library's
    ``gzip.GzipFile``. Both read every member of a multi-member file and check each member's CRC-32 and length
    when they reach its end (a damaged or truncated stream raises)."""
    if _isal_decompress is not None and _IsalGzipReader is not None:
        try:
            return _IsalGzipReader(f, _GZ_INPUT_BYTES)
        except TypeError:  # a private class of isal's: another version may take other arguments
            pass
    return gzip.GzipFile(fileobj=f, mode="rb")


def _read_fully(reader, view: memoryview) -> int:
    """Fill ``view`` from ``reader``; the bytes read, fewer than ``len(view)`` only at the end of the stream."""
    n = 0
    while n < len(view):
        k = reader.readinto(view[n:])
        if not k:
            break
        n += k
    return n


def _damaged(path: Path, exc: BaseException) -> VolumeFileError:
    return VolumeFileError(f"{path}: not a readable NIfTI file, damaged or truncated ({_one_line(exc)})")


def _unadvised_bytes(n: int) -> np.ndarray:
    """A uint8 buffer of ``n`` bytes from an anonymous map, without NumPy's huge-page advice (see
    :mod:`carmnav._memory`: the first touch of an advised buffer may compact memory)."""
    return np.frombuffer(mmap.mmap(-1, max(1, n), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS), dtype=np.uint8)


class _Inflater:
    """A worker thread that inflates a whole gzip file, in order, into chunk buffers of :data:`_GZ_CHUNK_BYTES`
    (at most :data:`_GZ_BUFFERS` of them; a buffer is reused once the consumer has moved past it).

    :meth:`pieces` yields the inflated bytes in order. The worker reads the stream to its end, so that its
    members' CRC-32 and length trailers are checked; an error it meets is raised by :meth:`pieces`.
    """

    def __init__(self, f):
        import queue
        import threading

        self._reader = _gzip_reader(f)
        self._chunk = max(1, int(_GZ_CHUNK_BYTES))
        self._free: queue.Queue = queue.Queue()
        self._done: queue.Queue = queue.Queue()
        self._made = 0
        self._stop = threading.Event()
        self.total = 0
        self._thread = threading.Thread(target=self._run, name="carmnav-gunzip", daemon=True)
        self._thread.start()

    def _buffer(self) -> np.ndarray:
        if self._made < _GZ_BUFFERS and self._free.empty():
            self._made += 1
            return _unadvised_bytes(self._chunk)
        return self._free.get()

    def _run(self) -> None:
        try:
            total = 0
            while not self._stop.is_set():
                buf = self._buffer()
                if self._stop.is_set() or buf.size < self._chunk:
                    return
                k = _read_fully(self._reader, memoryview(buf))
                total += k
                if k:
                    self._done.put(("chunk", buf, k))
                if k < buf.size:
                    break
            self._done.put(("end", None, total))
        except BaseException as e:  # handed to the consumer, which raises it
            self._done.put(("error", e, 0))

    def pieces(self):
        """The inflated bytes in order, as uint8 views of the chunk buffers; a buffer goes back to the worker when
        the next piece is asked for."""
        while True:
            kind, buf, k = self._done.get()
            if kind == "error":
                raise buf
            if kind == "end":
                self.total = k
                return
            try:
                yield buf[:k]
            finally:
                self._free.put(buf)

    def close(self) -> None:
        self._stop.set()
        self._free.put(np.empty(0, dtype=np.uint8))  # wakes a worker waiting for a buffer
        self._thread.join()
        self._reader.close()


class _Head:
    """The first bytes of the inflated stream, gathered from :meth:`_Inflater.pieces` as far as asked for; the
    rest of the piece that held the last byte asked for is kept in :attr:`rest`."""

    def __init__(self, pieces):
        self.bytes = bytearray()
        self.rest = np.empty(0, dtype=np.uint8)
        self._pieces = pieces

    def take(self, n: int) -> bool:
        """Gather the first ``n`` bytes; False when the stream ends before."""
        while len(self.bytes) < n:
            if not self.rest.size:
                piece = next(self._pieces, None)
                if piece is None:
                    return False
                self.rest = piece
            t = min(n - len(self.bytes), self.rest.size)
            self.bytes += self.rest[:t].tobytes()
            self.rest = self.rest[t:]
        return True


def _nifti_head(path: Path, head: _Head):
    """The nibabel image of a NIfTI file's header (and extensions) at the start of ``head``, whose data proxy is
    never read, and the data offset; the header's bytes are gathered as far as the data offset."""
    if not head.take(4) or (cls := _nifti_class(bytes(head.bytes[:4]))) is None:
        raise VolumeFileError(f"{path}: not a NIfTI file (no NIfTI-1 or NIfTI-2 header); check the file")
    size = cls.header_class.template_dtype.itemsize  # 348 or 540
    head.take(size + 4)  # the header, then the 4 bytes of the extension flag
    if len(head.bytes) < size:
        raise VolumeFileError(f"{path}: NIfTI file is truncated: its header needs {size} bytes, the file holds "
                              f"{len(head.bytes)}")
    try:
        offset = int(cls.header_class(binaryblock=bytes(head.bytes[:size]), check=False).get_data_offset())
    except Exception as e:  # nibabel raises assorted errors on corrupt headers
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({_one_line(e)})") from None
    if offset > len(head.bytes):  # extensions between the header and the data
        if offset > _DEFLATE_MAX_RATIO * (path.stat().st_size + (64 << 10)):
            raise VolumeFileError(f"{path}: NIfTI header is corrupt: its data offset {offset} lies beyond what the "
                                  "compressed file can hold")
        head.take(offset)
    try:
        img = cls.from_bytes(bytes(head.bytes))
        data_offset = int(img.dataobj.offset)
    except Exception as e:
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({_one_line(e)})") from None
    if not head.take(data_offset):
        raise VolumeFileError(f"{path}: NIfTI file is truncated: its data starts at byte {data_offset}, the file "
                              f"holds {len(head.bytes)}")
    return img, data_offset


class _Float32Sink:
    """Converts the voxel bytes of a NIfTI file, given in order in pieces of any length, into a flat float32
    array: the file's values times slope plus intercept as nibabel's ArrayProxy applies them (see
    :func:`_nifti_float32`). Bytes past the voxels the header announces are ignored."""

    def __init__(self, out_flat: np.ndarray, dtype: np.dtype, slope, inter):
        self.out, self.dtype = out_flat, dtype
        self.slope, self.inter = slope, inter
        self.unscaled = slope == 1.0 and inter == 0.0
        self.exact32 = not self.unscaled and _float32_scaling_is_exact(dtype, float(slope), float(inter))
        self.filled = 0
        self._carry = np.empty(0, dtype=np.uint8)  # the first bytes of a voxel that a piece's end cut

    def feed(self, data: np.ndarray) -> None:
        size = self.dtype.itemsize
        if self._carry.size:
            k = size - self._carry.size
            first, data = np.concatenate([self._carry, data[:k]]), data[k:]
            self._carry = first if first.size < size else np.empty(0, dtype=np.uint8)
            if first.size < size:
                return
            self._convert(first)
        n = min(data.size // size, self.out.size - self.filled)
        if n:
            self._convert(data[:n * size])
        if self.filled < self.out.size and data.size > n * size:
            self._carry = data[n * size:].copy()

    def _convert(self, raw: np.ndarray) -> None:
        part = raw.view(self.dtype)
        dst = self.out[self.filled:self.filled + part.size]
        if self.exact32:  # integers times an integer slope plus an integer: exact in float32
            np.multiply(part, np.float32(self.slope), out=dst, casting="unsafe")
            dst += np.float32(self.inter)
        elif self.unscaled:
            np.copyto(dst, part, casting="unsafe")
        else:  # as ArrayProxy does: the file's values times slope plus inter, in nibabel's dtype
            from nibabel.volumeutils import apply_read_scaling

            np.copyto(dst, apply_read_scaling(part, self.slope, self.inter), casting="unsafe")
        self.filled += part.size


def _read_nifti_gz_float32(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A gzipped NIfTI-1/2 file's voxels as float32 (I, J, K), Fortran-ordered, and ``ct_from_voxel``, inflated
    straight into that array: the same values as ``np.asanyarray(nib.load(path).dataobj).astype(np.float32)``.

    A worker thread (:class:`_Inflater`) inflates the stream from its first byte, chunk by chunk (ISA-L releases
    the GIL while it inflates), while this thread imports nibabel, parses the header from the first chunk and
    converts each finished chunk into its place in the float32 array (:class:`_Float32Sink`): the import, the
    conversion and the first touch of the array's pages overlap the single-threaded inflation, and neither the
    whole compressed nor the whole decompressed file is ever held in memory. The stream is read to its end before
    the array is returned, so that a damaged or truncated file (bad CRC, missing trailer, fewer voxels than the
    header announces) is reported; the voxel bytes the header announces are checked against the most the
    compressed file can hold before the array is allocated, and the array's memory (an anonymous map,
    :func:`carmnav._memory.empty`) is committed only as the voxels arrive.
    """
    try:
        f = open(path, "rb")
    except OSError as e:
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({_one_line(e)})") from None
    with f:
        inflater = _Inflater(f)  # inflates while nibabel is imported and the header parsed
        try:
            return _fill_from_stream(path, inflater)
        except VolumeFileError:
            raise
        except (*_GZ_ERRORS, *_ISAL_ERRORS) as e:
            raise _damaged(path, e) from None
        finally:
            inflater.close()


def _fill_from_stream(path: Path, inflater: _Inflater) -> tuple[np.ndarray, np.ndarray]:
    """The body of :func:`_read_nifti_gz_float32`, consuming ``inflater``'s pieces."""
    import nibabel  # noqa: F401  (its import overlaps the inflation the caller started)

    pieces = inflater.pieces()
    head = _Head(pieces)
    img, offset = _nifti_head(path, head)
    header, proxy = img.header, img.dataobj
    try:
        shape = tuple(int(n) for n in header.get_data_shape())
        dtype = np.dtype(header.get_data_dtype())
        slope, inter = np.asanyarray(proxy.slope), np.asanyarray(proxy.inter)
        affine = np.asarray(img.affine, dtype=float)
    except Exception as e:  # nibabel raises assorted errors on corrupt headers
        raise VolumeFileError(f"{path}: not a readable NIfTI file ({_one_line(e)})") from None
    count = int(np.prod(shape, dtype=object))
    need = offset + count * dtype.itemsize
    most = _DEFLATE_MAX_RATIO * (path.stat().st_size + (64 << 10))
    if need > most:
        raise VolumeFileError(f"{path}: NIfTI file is truncated or its header is corrupt: data shape {shape} needs "
                              f"{need} bytes, the compressed file can hold at most {most}")
    if len(shape) > 3 and all(n == 1 for n in shape[3:]):
        shape = shape[:3]
    if len(shape) != 3:
        raise VolumeFileError(
            f"{path}: not a 3D volume (data shape {shape}); give a single 3D CT, not a 2D image or a series"
        )
    if not (np.issubdtype(dtype, np.number) or dtype.kind == "b"):
        raise VolumeFileError(f"{path}: voxel type {dtype} is not numeric")
    out = empty(shape, dtype=np.float32, order="F")
    sink = _Float32Sink(out.reshape(-1, order="F"), dtype, slope, inter)  # a view: NIfTI's voxel order is Fortran's
    sink.feed(np.frombuffer(bytes(head.bytes[offset:]), dtype=np.uint8))
    sink.feed(head.rest)
    for piece in pieces:
        sink.feed(piece)
    if sink.filled < count:
        raise VolumeFileError(f"{path}: NIfTI file is truncated or its header is corrupt: data shape {shape} needs "
                              f"{need} bytes, the file holds {inflater.total}")
    return out, affine


def _float32_scaling_is_exact(dtype, slope: float, inter: float) -> bool:
    """Whether ``raw * slope + inter`` of every value of the integer ``dtype`` is an integer below 2^24, so that
    float32 arithmetic gives the float64 result exactly (nibabel scales in float64, then it is cast)."""
    if not np.issubdtype(dtype, np.integer) or np.dtype(dtype).itemsize > 2:
        return False
    if not (slope.is_integer() and inter.is_integer()):
        return False
    info = np.iinfo(dtype)
    return max(abs(info.min), abs(info.max)) * abs(slope) + abs(inter) < 2**24


def _sitk_to_array(img, source: str):
    import SimpleITK as sitk

    if img.GetDimension() != 3 or img.GetNumberOfComponentsPerPixel() != 1:
        raise VolumeFileError(
            f"{source}: not a scalar 3D volume (dimension {img.GetDimension()}, "
            f"{img.GetNumberOfComponentsPerPixel()} components)"
        )
    arr = sitk.GetArrayFromImage(img).transpose(2, 1, 0)  # (k, j, i) -> (i, j, k)
    direction = np.array(img.GetDirection(), dtype=float).reshape(3, 3)
    spacing = np.array(img.GetSpacing(), dtype=float)
    lps_from_voxel = np.eye(4)
    lps_from_voxel[:3, :3] = direction * spacing
    lps_from_voxel[:3, 3] = img.GetOrigin()
    return arr, RAS_FROM_LPS @ lps_from_voxel


_MET_BYTES = {"MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4, "MET_UINT": 4,
              "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4,
              "MET_DOUBLE": 8}


def _check_metaimage_header(path: Path) -> None:
    """Validate a MetaImage (.mha/.mhd) header before ITK parses it.

    ITK's MetaIO trusts the header: a negative ``NDims`` crashes the process (segmentation fault) and a corrupt
    ``DimSize`` makes it allocate whatever the header says. The fields that size the image are checked here,
    and for inline raw data (``ElementDataFile = LOCAL``) the bytes present against the bytes announced.
    """
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    fields: dict[str, str] = {}
    data_offset = None
    pos = 0
    while pos < len(head):
        end = head.find(b"\n", pos)
        line_end = len(head) if end < 0 else end + 1
        line = head[pos:line_end].decode("latin-1").strip()
        pos = line_end
        if "=" not in line:
            continue
        key, _, value = line.partition("=")
        fields[key.strip().lower()] = value.strip()
        if key.strip().lower() == "elementdatafile":
            data_offset = pos
            break
    if data_offset is None:
        raise VolumeFileError(f"{path}: not a MetaImage file (no 'ElementDataFile' line in its header)")

    def numbers(key, count, kind):
        if key not in fields:
            return None
        try:
            vals = [kind(v) for v in fields[key].split()]
        except ValueError:
            vals = []
        if len(vals) != count or not all(np.isfinite(vals)):
            raise VolumeFileError(f"{path}: corrupt MetaImage header: {key} = {fields[key][:60]!r} "
                                  f"(expected {count} numbers)")
        return vals

    ndims = numbers("ndims", 1, int)
    if ndims is None or not 1 <= ndims[0] <= 8:
        raise VolumeFileError(f"{path}: corrupt MetaImage header: NDims = {fields.get('ndims')!r}")
    n = ndims[0]
    dims = numbers("dimsize", n, int)
    if dims is None or min(dims) < 1:
        raise VolumeFileError(f"{path}: corrupt MetaImage header: DimSize = {fields.get('dimsize')!r}")
    for key in ("elementspacing", "elementsize", "offset", "origin", "position", "centerofrotation"):
        numbers(key, n, float)
    for key in ("transformmatrix", "rotation", "orientation"):
        numbers(key, n * n, float)
    channels = numbers("elementnumberofchannels", 1, int) or [1]
    if not 1 <= channels[0] <= 64:
        raise VolumeFileError(f"{path}: corrupt MetaImage header: ElementNumberOfChannels = {channels[0]}")
    itemsize = _MET_BYTES.get(fields.get("elementtype", "").upper())
    if itemsize is None:
        raise VolumeFileError(f"{path}: unsupported MetaImage ElementType {fields.get('elementtype')!r}")
    need = int(np.prod(dims, dtype=object)) * channels[0] * itemsize
    if fields["elementdatafile"].upper() == "LOCAL":
        have = path.stat().st_size - data_offset
        compressed = fields.get("compresseddata", "false").lower() == "true"
        # zlib cannot compress better than about 1032:1, so compressed data bounds the voxel count too.
        if (not compressed and have < need) or (compressed and need > 1100 * have + 4096):
            raise VolumeFileError(f"{path}: MetaImage file is truncated or its header is corrupt: DimSize {dims} "
                                  f"needs {need} bytes of voxel data, the file holds {have}")


@contextlib.contextmanager
def _quiet_itk():
    """Silence ITK's own warnings (printed straight to stderr, e.g. "No Series were found") while reading: the
    readers turn every problem into one :class:`VolumeFileError` line, and the CLI prints only that."""
    import SimpleITK as sitk

    before = sitk.ProcessObject.GetGlobalWarningDisplay()
    sitk.ProcessObject.SetGlobalWarningDisplay(False)
    try:
        yield
    finally:
        sitk.ProcessObject.SetGlobalWarningDisplay(before)


def _read_itk(path: Path):
    import SimpleITK as sitk

    if _suffix(path) in (".mha", ".mhd"):
        _check_metaimage_header(path)
    try:
        with _quiet_itk():
            img = sitk.ReadImage(str(path))
    except RuntimeError as e:
        raise VolumeFileError(f"{path}: not a readable image ({_itk_message(e)})") from None
    except MemoryError:
        raise VolumeFileError(f"{path}: the header announces an image too large for memory; is it corrupt?") from None
    return _sitk_to_array(img, str(path))


def _read_dicom_series(folder: Path):
    import SimpleITK as sitk

    reader = sitk.ImageSeriesReader()
    try:
        with _quiet_itk():
            ids = reader.GetGDCMSeriesIDs(str(folder))
    except RuntimeError:
        ids = ()
    if not ids:
        raise VolumeFileError(f"{folder}: no DICOM series found in this folder")
    if len(ids) > 1:
        raise VolumeFileError(f"{folder}: {len(ids)} DICOM series found; put one series per folder")
    with _quiet_itk():
        files = reader.GetGDCMSeriesFileNames(str(folder), ids[0])
    reader.SetFileNames(files)
    try:
        with _quiet_itk():
            img = reader.Execute()
    except RuntimeError as e:
        raise VolumeFileError(f"{folder}: DICOM series could not be read ({_itk_message(e)})") from None
    if img.GetDimension() == 3 and img.GetSize()[2] < 2:
        raise VolumeFileError(f"{folder}: the DICOM series has a single slice; a CT volume needs several")
    return _sitk_to_array(img, str(folder))


def load_volume(path, name: str | None = None) -> Volume:
    """Load a CT volume (HU) from NIfTI, NRRD, MetaImage or a DICOM series folder.

    Raises :class:`~carmnav.errors.VolumeFileError` with the reason when the file cannot be used.
    """
    arr, affine = _read_array(path, float32=True)
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise VolumeFileError(f"{path}: voxel type {arr.dtype} is not numeric")
    return Volume(arr.astype(np.float32, copy=False), affine, name=name or Path(path).name)


def read_label_table(path) -> dict[int, str]:
    """Read a label table: CSV with columns ``id`` and ``name`` (or TotalSegmentator's ``structure``)."""
    path = Path(path)
    if not path.exists():
        raise LabelError(f"{path}: label table not found")
    try:
        # utf-8-sig: spreadsheet exports start with a byte-order mark that would hide the first column's name.
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.DictReader(f))
    except (UnicodeDecodeError, csv.Error) as e:
        raise LabelError(f"{path}: not a readable CSV label table ({e})") from None
    except OSError as e:
        raise LabelError(f"{path}: label table cannot be read ({e.strerror or e})") from None
    if not rows:
        raise LabelError(f"{path}: label table is empty")
    keys = set(rows[0].keys())
    name_key = "name" if "name" in keys else "structure" if "structure" in keys else None
    if "id" not in keys or name_key is None:
        raise LabelError(f"{path}: label table needs columns 'id' and 'name' (or 'structure'); has {sorted(keys)}")
    out = {}
    for r in rows:
        try:
            out[int(r["id"])] = str(r[name_key]).strip()
        except (TypeError, ValueError):
            raise LabelError(f"{path}: label id {r['id']!r} is not an integer") from None
    return out


@dataclass(frozen=True, eq=False)
class _LoadedLabelMap(LabelMap):
    """A :class:`LabelMap` read by :func:`load_labels`, which remembers the label names file it looked for when
    that file was missing, so that an unknown name says so instead of "0 names known"."""

    missing_names_file: Path | None = None

    def id_of(self, name: str) -> int:
        if not self.names and self.missing_names_file is not None:
            raise LabelError(f"unknown label name {name!r}: the label map has no names because its label names file "
                             f"is missing (looked for {self.missing_names_file}); write an id,name CSV table there")
        return super().id_of(name)


def load_labels(path, names=None) -> LabelMap:
    """Load a label volume. ``names``: a dict id -> name, a CSV path, or None (a ``labels.csv`` beside it; when
    it is missing the map has no names, and looking one up says where the file was looked for)."""
    arr, affine = _read_array(path)
    missing = None
    if names is None:
        csv_path = Path(path).parent / "labels.csv"
        if csv_path.exists():
            names = read_label_table(csv_path)
        else:
            names, missing = {}, csv_path
    elif isinstance(names, str | os.PathLike):
        names = read_label_table(names)
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise VolumeFileError(f"{path}: label values must be integers")
    return _LoadedLabelMap(arr.astype(np.int32), affine, names, missing_names_file=missing)


def _save_array(arr, affine, path, dtype, compress=False):
    path = Path(path)
    suffix = _suffix(path)
    if suffix in _NIFTI:
        import nibabel as nib

        img = nib.Nifti1Image(np.asarray(arr, dtype=dtype), affine)
        img.set_qform(affine, code=1)
        img.set_sform(affine, code=1)
        return atomic_write(path, lambda p: nib.save(img, str(p)), suffix=suffix)
    if suffix in _ITK:
        import SimpleITK as sitk

        lps = RAS_FROM_LPS @ affine
        spacing = np.linalg.norm(lps[:3, :3], axis=0)
        img = sitk.GetImageFromArray(np.asarray(arr, dtype=dtype).transpose(2, 1, 0))
        img.SetSpacing(spacing.tolist())
        img.SetDirection((lps[:3, :3] / spacing).ravel().tolist())
        img.SetOrigin(lps[:3, 3].tolist())
        return atomic_write(path, lambda p: sitk.WriteImage(img, str(p), bool(compress)), suffix=suffix)
    raise VolumeFileError(f"{path}: cannot write format {suffix!r}; use .nii.gz, .nrrd or .mha")


def save_volume(volume: Volume, path, dtype=np.int16, compress: bool = False) -> Path:
    """Write a volume (HU, default int16, rounded) to NIfTI, NRRD or MetaImage, atomically.

    ``compress`` gzips the data of a NRRD or MetaImage (SimpleITK's ``useCompression``); a NIfTI is compressed
    when its name ends in ``.nii.gz``.

    Raises :class:`~carmnav.errors.VolumeFileError` when the values do not fit an integer ``dtype`` (they
    would wrap around, e.g. 40000 HU to -25536); save those with ``dtype=np.float32``.
    """
    hu = volume.hu
    if np.issubdtype(dtype, np.integer):
        hu = np.round(hu)
        info = np.iinfo(dtype)
        lo, hi = float(hu.min()), float(hu.max())
        if lo < info.min or hi > info.max:
            raise VolumeFileError(
                f"{path}: volume values span [{lo:.0f}, {hi:.0f}], outside the {np.dtype(dtype).name} range "
                f"[{info.min}, {info.max}]; save with dtype=np.float32"
            )
    return _save_array(hu, volume.ct_from_voxel, path, dtype, compress)


def save_labels(label_map: LabelMap, path) -> Path:
    """Write a label map (uint8 if it fits, else int32) to NIfTI, NRRD or MetaImage, atomically."""
    dtype = np.uint8 if label_map.labels.max(initial=0) < 256 and label_map.labels.min(initial=0) >= 0 else np.int32
    return _save_array(label_map.labels, label_map.ct_from_voxel, path, dtype)


def write_label_table(names: dict[int, str], path) -> Path:
    """Write an ``id,name`` CSV label table atomically."""

    def _write(p):
        with open(p, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["id", "name"])
            for k in sorted(names):
                w.writerow([k, names[k]])

    return atomic_write(path, _write, suffix=".csv")
