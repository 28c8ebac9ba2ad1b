"""carmnav._memory: large arrays from a map without huge-page advice, checked in the kernel's own account of the
process's mappings (/proc/self/smaps VmFlags: "hg" marks MADV_HUGEPAGE)."""

from pathlib import Path

import numpy as np
import pytest

from carmnav._memory import LARGE_BYTES, empty, numpy_hugepages


def _vm_flags(a: np.ndarray) -> set[str] | None:
    """The VmFlags of the mapping that holds ``a``'s middle byte (None where smaps does not list them; NumPy
    advises from the first 2 MB boundary on, which splits the mapping there)."""
    addr = a.__array_interface__["data"][0] + a.nbytes // 2
    flags, inside = None, False
    for line in Path("/proc/self/smaps").read_text().splitlines():
        head = line.split()[0]
        if "-" in head and all(c in "0123456789abcdef-" for c in head):
            lo, hi = (int(x, 16) for x in head.split("-"))
            inside = lo <= addr < hi
        elif inside and line.startswith("VmFlags:"):
            flags = set(line.split()[1:])
    return flags


@pytest.mark.parametrize("order", ["C", "F"])
def test_large_arrays_are_plain_zeroed_writable_arrays_of_the_asked_layout(order):
    shape = (64, 512, LARGE_BYTES // (64 * 512 * 4) + 1)
    a = empty(shape, np.float32, order=order)
    assert a.shape == shape and a.dtype == np.float32 and a.flags.writeable
    assert a.flags.c_contiguous if order == "C" else a.flags.f_contiguous
    assert a.nbytes >= LARGE_BYTES and not a.any()  # an anonymous map is zero-filled
    a[1, 2, 3] = 7.0
    assert a.sum() == 7.0 and np.array_equal(np.ravel(a, order="K").nonzero()[0].size, 1)
    b = empty((10, 3), np.float64)
    assert b.shape == (10, 3) and b.dtype == np.float64 and b.flags.owndata  # small: plain np.empty


def test_the_large_map_has_no_huge_page_advice_where_numpy_s_own_array_has_it():
    if not Path("/proc/self/smaps").exists():
        pytest.skip("no /proc/self/smaps on this system")
    n = 2 * LARGE_BYTES // 4
    previous = numpy_hugepages(True)
    try:
        ours, theirs = empty(n, np.float32), np.empty(n, np.float32)
        f_ours, f_theirs = _vm_flags(ours), _vm_flags(theirs)
    finally:
        numpy_hugepages(previous)
    if f_theirs is None:
        pytest.skip("smaps lists no VmFlags here")
    if "hg" not in f_theirs:
        pytest.skip("this NumPy or kernel gives no huge-page advice to its arrays")
    assert "hg" not in f_ours


def test_numpy_hugepages_returns_the_previous_setting():
    first = numpy_hugepages(False)
    try:
        assert numpy_hugepages(True) is False
        assert numpy_hugepages(False) is True
    finally:
        numpy_hugepages(first)


@pytest.mark.parametrize("user_choice", [None, "1"])
def test_the_command_turns_numpy_s_advice_off_unless_the_user_set_numpy_s_switch(monkeypatch, user_choice):
    from carmnav.cli._main import main

    if user_choice is None:
        monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    else:
        monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", user_choice)
    first = numpy_hugepages(True)
    try:
        with pytest.raises(SystemExit):
            main(["--help"])
        assert numpy_hugepages(True) is (user_choice is not None)
    finally:
        numpy_hugepages(first)
