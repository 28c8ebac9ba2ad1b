"""Label maps with names, ROIs against analytic boxes and ellipsoids, HU to mu."""

import numpy as np
import pytest

from carmnav.ct import (
    MU_WATER_PER_MM,
    LabelMap,
    hu_to_mu,
    load_labels,
    mu_to_hu,
    read_label_table,
    roi,
    save_labels,
    write_label_table,
)
from carmnav.errors import InputError, LabelError
from carmnav.geometry import from_rotvec

TOTALSEG_CSV = "group,original_idx,structure,id\norgans,1,spleen,1\nvertebrae,29,vertebrae_L3,29\n" \
               "vertebrae,31,vertebrae_L1,31\nvertebrae,32,vertebrae_T12,32\n"


def _oblique(spacing, origin=(10.0, -20.0, 5.0)):
    a = from_rotvec([0.4, 0.1, -0.7], origin)
    a[:3, :3] = a[:3, :3] @ np.diag(spacing)
    return a


# --- HU to mu ----------------------------------------------------------------------------------------------
def test_hu_to_mu_linear_model():
    hu = np.array([-2000.0, -1000.0, 0.0, 1000.0, 3000.0])
    mu = hu_to_mu(hu)
    assert mu.dtype == np.float32
    np.testing.assert_allclose(mu, [0, 0, 0.02, 0.04, 0.08], rtol=1e-6)
    np.testing.assert_allclose(hu_to_mu(hu, mu_water_per_mm=0.03), [0, 0, 0.03, 0.06, 0.12], rtol=1e-6)
    np.testing.assert_allclose(hu_to_mu(hu, threshold_hu=500.0), [0, 0, 0, 0.04, 0.08], rtol=1e-6)
    np.testing.assert_allclose(mu_to_hu(hu_to_mu(hu[1:])), hu[1:], atol=0.1)
    assert MU_WATER_PER_MM == 0.02


# --- label tables ------------------------------------------------------------------------------------------
def test_totalsegmentator_table_and_id_name_table(tmp_path):
    ts = tmp_path / "ts.csv"
    ts.write_text(TOTALSEG_CSV)
    assert read_label_table(ts) == {1: "spleen", 29: "vertebrae_L3", 31: "vertebrae_L1", 32: "vertebrae_T12"}
    plain = write_label_table({2: "kidney_right", 5: "liver"}, tmp_path / "plain.csv")
    assert read_label_table(plain) == {2: "kidney_right", 5: "liver"}
    # Spreadsheet exports start with a byte-order mark; the first column must still be found.
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbfid,name\n3,aorta\n")
    assert read_label_table(bom) == {3: "aorta"}


@pytest.mark.parametrize(
    "content, match",
    [("", "empty"), ("id,name\n", "empty"), ("a,b\n1,2\n", "columns"), ("id,name\nx,liver\n", "integer"),
     (b"id,name\n1,\xff\xfe\n", "CSV")],
)
def test_bad_label_tables(tmp_path, content, match):
    p = tmp_path / "labels.csv"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(LabelError, match=match):
        read_label_table(p)
    with pytest.raises(LabelError, match="not found"):
        read_label_table(tmp_path / "absent.csv")


def test_load_labels_names_from_csv_beside_dict_or_path(tmp_path):
    a = _oblique([1.0, 1.0, 2.0])
    lab = np.zeros((6, 5, 4), np.int32)
    lab[1:3, 1:3, 1:3] = 31
    lab[4, 4, 3] = 32
    path = save_labels(LabelMap(lab, a), tmp_path / "labels.nii.gz")
    (tmp_path / "labels.csv").write_text(TOTALSEG_CSV)
    lm = load_labels(path)
    assert lm.names[31] == "vertebrae_L1"
    assert lm.present() == {31: "vertebrae_L1", 32: "vertebrae_T12"}
    assert load_labels(path, names={31: "L1"}).names == {31: "L1"}
    other = tmp_path / "other.csv"
    other.write_text("id,name\n31,first_lumbar\n")
    assert load_labels(path, names=other).id_of("first_lumbar") == 31
    assert load_labels(path, names=str(other)).id_of("first_lumbar") == 31
    np.testing.assert_array_equal(lm.mask("vertebrae_L1"), lab == 31)
    np.testing.assert_array_equal(lm.mask(["vertebrae_L1", 32]), lab > 0)


def test_unknown_label_names_suggest_close_ones():
    lm = LabelMap(np.zeros((3, 3, 3), np.int32), np.eye(4), {31: "vertebrae_L1", 32: "vertebrae_T12"})
    with pytest.raises(LabelError) as err:
        lm.id_of("vertebrae_L2")
    msg = str(err.value)
    assert "vertebrae_L2" in msg and "vertebrae_L1" in msg and "\n" not in msg
    with pytest.raises(LabelError):
        roi(lm, "liver")
    with pytest.raises(LabelError, match="no voxels"):
        roi(lm, "vertebrae_T12")  # in the table, absent from the volume
    with pytest.raises(LabelError, match="id 77"):
        roi(lm, 77)  # neither in the table nor in the volume
    assert isinstance(err.value, InputError)


def test_label_map_rejects_non_integer_values():
    with pytest.raises(InputError):
        LabelMap(np.full((2, 2, 2), 1.5), np.eye(4))
    with pytest.raises(InputError):
        LabelMap(np.zeros((2, 2)), np.eye(4))
    with pytest.raises(InputError):
        LabelMap(np.zeros((2, 2, 2), np.int32), np.zeros((4, 4)))


# --- ROI ---------------------------------------------------------------------------------------------------
def test_roi_of_box_is_analytic():
    spacing = np.array([1.0, 2.0, 0.5])
    a = _oblique(spacing)
    lab = np.zeros((30, 24, 20), np.int32)
    lo, hi = np.array([5, 4, 3]), np.array([15, 10, 17])  # 10 x 6 x 14 voxels
    lab[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = 29
    r = roi(LabelMap(lab, a, {29: "vertebrae_L3"}), "vertebrae_L3")
    n = hi - lo
    assert r.name == "vertebrae_L3" and r.n_voxels == int(np.prod(n))
    assert r.volume_mm3 == pytest.approx(np.prod(n) * np.prod(spacing))
    centre_ijk = (lo + hi - 1) / 2
    np.testing.assert_allclose(r.centre_ct, a[:3, :3] @ centre_ijk + a[:3, 3], atol=1e-9)
    # Discrete uniform distribution of n centres at pitch s: std = s sqrt((n^2 - 1) / 12) (sample std, ddof=1
    # gives n / (n - 1) times the variance).
    std = spacing * np.sqrt((n**2 - 1) / 12 * np.prod(n) / (np.prod(n) - 1))
    order = np.argsort(std)[::-1]
    np.testing.assert_allclose(r.std_mm, std[order], rtol=1e-9)
    dirs = a[:3, :3] / spacing
    np.testing.assert_allclose(np.abs(np.sum(r.axes_ct * dirs[:, order], axis=0)), 1.0, atol=1e-9)
    assert np.linalg.det(r.axes_ct) == pytest.approx(1.0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0] - 1) for y in (lo[1], hi[1] - 1) for z in (lo[2], hi[2] - 1)])
    c_ct = corners @ a[:3, :3].T + a[:3, 3]
    np.testing.assert_allclose(r.bbox_min_ct, c_ct.min(axis=0), atol=1e-9)
    np.testing.assert_allclose(r.bbox_max_ct, c_ct.max(axis=0), atol=1e-9)
    # By id gives the same.
    np.testing.assert_allclose(roi(LabelMap(lab, a), 29).centre_ct, r.centre_ct)


def test_roi_of_ellipsoid_axes_and_std():
    semi = np.array([18.0, 10.0, 6.0])
    q = from_rotvec([0.3, 0.8, -0.2])[:3, :3]
    centre = np.array([3.0, -4.0, 5.0])
    sp = 0.5
    n = 90
    a = np.diag([sp, sp, sp, 1.0])
    a[:3, 3] = centre - sp * (n - 1) / 2
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    p = ijk * sp + a[:3, 3] - centre
    local = p @ q  # coordinates along the ellipsoid's axes
    inside = np.sum((local / semi) ** 2, axis=1) <= 1
    lab = inside.reshape(n, n, n).astype(np.int32) * 5
    r = roi(LabelMap(lab, a, {5: "blob"}), "blob")
    np.testing.assert_allclose(r.centre_ct, centre, atol=0.05)
    np.testing.assert_allclose(r.std_mm, semi / np.sqrt(5), rtol=0.02)  # solid ellipsoid: a / sqrt(5)
    np.testing.assert_allclose(np.abs(np.sum(r.axes_ct * q, axis=0)), 1.0, atol=1e-3)
    assert r.volume_mm3 == pytest.approx(4 / 3 * np.pi * np.prod(semi), rel=0.02)
    # Deterministic signs: each axis points to the positive side of its largest component.
    for c in range(2):
        assert r.axes_ct[np.argmax(np.abs(r.axes_ct[:, c])), c] > 0
