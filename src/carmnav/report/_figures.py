"""Figures for reports (matplotlib, Agg backend), returned as PNG bytes."""

from __future__ import annotations

import io

import numpy as np

__all__ = ["png_bytes", "phantom_overview", "image_panel", "pyplot"]


def pyplot():
    """matplotlib.pyplot on the Agg backend (no screen), for stages that draw report figures."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


_plt = pyplot  # the name the report's own figures use


def png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def phantom_overview(volume, labels, markers_ct, marker_ids=()) -> bytes:
    """Axial, coronal and sagittal slices through the volume centre (HU window -400..1400) with label contours,
    and the marker layout seen from the posterior side and from the right."""
    plt = _plt()
    hu = volume.hu
    ci, cj, ck = (np.array(hu.shape) // 2).tolist()
    sp = volume.spacing
    fig, axes = plt.subplots(1, 5, figsize=(19, 4.2))
    views = [
        (f"axial (k = {ck})", hu[:, :, ck].T, labels.labels[:, :, ck].T, (sp[0], sp[1]), "i (x)", "j (y)"),
        (f"coronal (j = {cj})", hu[:, cj, :].T, labels.labels[:, cj, :].T, (sp[0], sp[2]), "i (x)", "k (z)"),
        (f"sagittal (i = {ci})", hu[ci, :, :].T, labels.labels[ci, :, :].T, (sp[1], sp[2]), "j (y)", "k (z)"),
    ]
    for ax, (title, img, lab, (sx, sy), xl, yl) in zip(axes[:3], views, strict=True):
        ax.imshow(img, cmap="gray", vmin=-400, vmax=1400, origin="lower", aspect=sy / sx)
        vert = np.where((lab >= 1) & (lab <= 5), lab, 0)
        if vert.any():
            ax.contour(vert, levels=np.arange(0.5, 6), cmap="tab10", linewidths=0.6, origin="lower")
        ax.set_title(title)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    for ax, (a, b, title) in zip(axes[3:], [(0, 2, "markers, posterior view (x, z)"),
                                            (1, 2, "markers, right view (y, z)")], strict=True):
        c = volume.corners_ct()
        ax.add_patch(plt.Rectangle((c[:, a].min(), c[:, b].min()), np.ptp(c[:, a]), np.ptp(c[:, b]),
                                   fill=False, ec="0.6"))
        ax.scatter(markers_ct[:, a], markers_ct[:, b], s=60, c="tab:green", ec="k")
        for mid, p in zip(marker_ids, markers_ct, strict=False):
            ax.annotate(mid, (p[a], p[b]), xytext=(4, 4), textcoords="offset points", fontsize=8)
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("xyz"[a] + " (mm, ct)")
        ax.set_ylabel("xyz"[b] + " (mm, ct)")
    fig.tight_layout()
    return png_bytes(fig)


def image_panel(images: list[tuple[str, np.ndarray]], cmap: str = "gray") -> bytes:
    """A row of 2D images (rows, cols) with titles, shown with row 0 at the top (image convention)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(images), figsize=(4.2 * len(images), 4.4), squeeze=False)
    for ax, (title, img) in zip(axes[0], images, strict=True):
        ax.imshow(img, cmap=cmap)
        ax.set_title(title)
        ax.set_xlabel("u (column)")
        ax.set_ylabel("v (row)")
    fig.tight_layout()
    return png_bytes(fig)
