"""Simulated gantry camera: colour images of the phantom's textured skin, the table and the 11 retro-reflective
markers, from a video camera on the C-arm's detector housing, posed by the kinematics (FK) for an orbital sweep
(-45..50 deg by default) during which the cart moves sideways with the orbital angle (6 mm/deg), so that the
camera at the sweep's ends looks at the flanks from the side (a plain orbital sweep sees the flank markers at
grazing angles only).

Rendering is a CPU ray cast (Open3D ``RaycastingScene``) through each pixel's ray of the distorted lens
(:meth:`Intrinsics.rays`), with a ring light at the camera: Lambert shading, optional Phong highlight (the
"weak" texture setting: low-contrast, slightly specular skin), markers as nearly saturated discs, Gaussian plus
shot sensor noise, 8-bit. The tracker's report of each camera pose adds position and angle noise.

Frames: tracker (mm, +z up), camera (OpenCV). The camera mount ``source_from_camera`` is fixed in the X-ray
source frame (:func:`gantry_mount`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from carmnav.errors import InputError
from carmnav.geometry import from_rotvec
from carmnav.reconstruction._intrinsics import Intrinsics, write_camera_poses, write_intrinsics

__all__ = ["CaptureConfig", "Capture", "simulate_capture", "gantry_mount", "render_view", "default_intrinsics",
           "TEXTURES"]

TEXTURES = ("textured", "weak")


def default_intrinsics(width: int = 640, height: int = 480) -> Intrinsics:
    """A 640x480-class video camera (about 56 deg horizontal field) with mild barrel distortion; scales with the
    size."""
    f = 0.875 * width
    return Intrinsics(width, height, f, f, (width - 1) / 2 + 3.0, (height - 1) / 2 - 2.0, (-0.08, 0.02, 4e-4, -3e-4))


def gantry_mount(device, aim_mm: float | None = None, offset_mm=(0.0, -80.0, -120.0)) -> np.ndarray:
    """``source_from_camera``: the camera on the detector housing, ``offset_mm`` from the detector centre (source
    frame: along columns, rows, beam), looking at the central-beam point ``aim_mm`` from the focal spot (default
    the isocentre distance a4 - 120 mm: inside the patient's back in the demo room at lift 0). Camera +x runs along the
    source frame's -y (the patient's long axis in the demo room)."""
    aim = device.a4_mm - 120.0 if aim_mm is None else float(aim_mm)
    c = np.array([offset_mm[0], offset_mm[1], device.sdd_mm + offset_mm[2]])
    z = np.array([0.0, 0.0, aim]) - c
    z /= np.linalg.norm(z)
    x = np.array([0.0, -1.0, 0.0])
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.column_stack([x, y, z])
    t[:3, 3] = c
    return t


@dataclass(frozen=True)
class CaptureConfig:
    """n_images : views along the sweep; orbital_range_deg : the orbital joint's sweep (edge value, degrees);
    width, height : image size, px; texture : 'textured' or 'weak'; noise_sigma : sensor noise (grey levels,
    0..255); tracker_sigma_mm, tracker_sigma_deg : the tracker's position and angle noise of each camera pose;
    lift_mm : lift reading during the sweep (0 puts the isocentre nearest the table); cart_shift_mm_per_deg : the
    C-arm's cart moves sideways (base x, towards the camera's side) by this many mm per degree of orbital angle,
    so that the camera at the sweep's ends looks at the flanks (0: a plain orbital sweep); specular : strength of the
    skin's highlight (ring light, Phong exponent 40; default 0.25 for 'weak', 0 for 'textured'); seed : noise
    seed."""

    n_images: int = 24
    orbital_range_deg: tuple[float, float] = (-45.0, 50.0)
    width: int = 800
    height: int = 600
    texture: str = "textured"
    noise_sigma: float = 2.0
    tracker_sigma_mm: float = 0.5
    tracker_sigma_deg: float = 0.1
    lift_mm: float = 0.0
    cart_shift_mm_per_deg: float = 6.0
    specular: float | None = None
    seed: int = 0

    def validate(self) -> None:
        if self.texture not in TEXTURES:
            raise InputError(f"texture must be one of {', '.join(TEXTURES)}, got {self.texture!r}")
        if not 2 <= self.n_images <= 200:
            raise InputError(f"number of images must be 2..200, got {self.n_images}")
        if not (64 <= self.width <= 4096 and 48 <= self.height <= 4096):
            raise InputError(f"image size must be 64..4096 x 48..4096 px, got {self.width}x{self.height}")
        if min(self.noise_sigma, self.tracker_sigma_mm, self.tracker_sigma_deg) < 0:
            raise InputError("noise sigmas must be >= 0")


@dataclass(frozen=True, eq=False)
class Capture:
    """images : list of (H, W, 3) uint8 RGB; tracker_from_camera : (N, 4, 4) true poses; tracked : (N, 4, 4) the
    tracker's noisy report; intrinsics; markers_tracker : (M, 3) true marker centres, mm; marker_ids;
    tracker_from_ct : the phantom's true pose; skin_tracker : the true skin mesh (tracker frame); q : (N, 8) joint
    readings of the sweep; config."""

    images: list
    tracker_from_camera: np.ndarray
    tracked: np.ndarray
    intrinsics: Intrinsics
    markers_tracker: np.ndarray
    marker_ids: tuple
    marker_radius_mm: float
    tracker_from_ct: np.ndarray
    skin_tracker: object
    q: np.ndarray
    config: CaptureConfig
    extra: dict = field(default_factory=dict)

    def names(self) -> list[str]:
        return [f"img_{i:03d}.png" for i in range(len(self.images))]

    def save(self, out_dir) -> dict[str, Path]:
        """images/img_NNN.png, poses.json (tracked), poses_true.json, intrinsics.json, tracker_markers.json (the
        tracker's marker set: the true centres, tracker frame), tracker_from_ct_true.json."""
        from PIL import Image

        from carmnav.io import atomic_write, ensure_folder, write_json, write_transform

        out = ensure_folder(out_dir, "capture folder")
        img_dir = ensure_folder(out / "images", "images folder")
        for name, im in zip(self.names(), self.images, strict=True):
            atomic_write(img_dir / name, lambda p, im=im: Image.fromarray(im).save(p, format="PNG"), suffix=".png")
        paths = {
            "images": img_dir,
            "poses": write_camera_poses(out / "poses.json", self.names(), self.tracked),
            "poses_true": write_camera_poses(out / "poses_true.json", self.names(), self.tracker_from_camera),
            "intrinsics": write_intrinsics(out / "intrinsics.json", self.intrinsics),
            "tracker_markers": write_json(out / "tracker_markers.json", {
                "frame": "tracker", "diameter_mm": 2 * self.marker_radius_mm,
                "markers": [{"id": m, "position_mm": p} for m, p in
                            zip(self.marker_ids, self.markers_tracker.tolist(), strict=True)]}),
        }
        write_transform(out / "tracker_from_ct_true.json", self.tracker_from_ct, "ct", "tracker")
        paths["tracker_from_ct_true"] = out / "tracker_from_ct_true.json"
        return paths


class _Scene:
    """The ray-casting scene in the tracker frame: skin (id 0), table (id 1), marker spheres (id 2..)."""

    def __init__(self, skin, markers_tracker, radius_mm, table_min, table_max, texture, seed, specular=None):
        import open3d as o3d

        self.o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        v = np.asarray(skin.vertices, dtype=np.float32)
        f = np.asarray(skin.faces, dtype=np.uint32)
        self.skin_id = self.scene.add_triangles(v, f)
        self.faces = skin.faces
        col = skin.colors.astype(np.float64) / 255.0 if skin.colors is not None else np.full((len(v), 3), 0.8)
        if texture == "weak":  # low-contrast skin: pull the colours 80 % towards their mean
            col = col.mean(axis=0) + 0.2 * (col - col.mean(axis=0))
        self.colors = col
        box = o3d.geometry.TriangleMesh.create_box(*(np.asarray(table_max) - np.asarray(table_min)))
        box.translate(np.asarray(table_min, dtype=float))
        self.table_id = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
        self.marker_ids = []
        for c in markers_tracker:
            s = o3d.geometry.TriangleMesh.create_sphere(radius_mm, resolution=48)
            s.translate(np.asarray(c, dtype=float))
            self.marker_ids.append(self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(s)))
        self.markers = np.asarray(markers_tracker, dtype=float).reshape(-1, 3)
        # fine solid texture (pores, fine hair, 2-9 mm periods) fixed to the skin: sum of random plane waves
        wrng = np.random.default_rng(seed + 5)
        k = wrng.normal(size=(32, 3))
        self.skin_waves = k / np.linalg.norm(k, axis=1, keepdims=True) * (2 * np.pi / wrng.uniform(2.0, 9.0, (32, 1)))
        self.skin_phase = wrng.uniform(0, 2 * np.pi, 32)
        self.radius = float(radius_mm)
        self.texture = texture
        self.specular = (0.25 if texture == "weak" else 0.0) if specular is None else float(specular)
        rng = np.random.default_rng(seed + 77)
        self.table_waves = rng.normal(size=(10, 2)) * rng.uniform(0.02, 0.2, size=(10, 1))
        self.table_phase = rng.uniform(0, 2 * np.pi, 10)

    def albedo_table(self, p):
        s = np.sin(p[:, :2] @ self.table_waves.T + self.table_phase).mean(axis=1)
        g = 0.35 + 0.12 * s
        return np.column_stack([g * 0.8, g * 0.95, g * 1.05])

    def cast(self, origin, dirs):
        rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], axis=1).astype(np.float32)
        return self.scene.cast_rays(self.o3d.core.Tensor(rays))


def render_view(scene: _Scene, intrinsics: Intrinsics, tracker_from_camera: np.ndarray, rng, noise_sigma: float,
                rays_camera: np.ndarray | None = None) -> np.ndarray:
    """One (H, W, 3) uint8 RGB image from camera pose ``tracker_from_camera``."""
    w, h = intrinsics.width, intrinsics.height
    if rays_camera is None:
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        rays_camera = intrinsics.rays(np.column_stack([uu.ravel(), vv.ravel()]))
    rot = tracker_from_camera[:3, :3]
    origin = tracker_from_camera[:3, 3]
    d = rays_camera @ rot.T
    ans = scene.cast(origin, d)
    t = ans["t_hit"].numpy().astype(float)
    gid = ans["geometry_ids"].numpy().astype(np.int64)
    prim = ans["primitive_ids"].numpy().astype(np.int64)
    buv = ans["primitive_uvs"].numpy().astype(float)
    nrm = ans["primitive_normals"].numpy().astype(float)
    hit = np.isfinite(t)
    p = origin + d * np.where(hit, t, 0.0)[:, None]
    rgb = np.full((len(t), 3), 0.06)  # the dark room behind
    cosang = np.abs(np.sum(nrm * d, axis=1))
    light = 0.25 + 0.75 * cosang  # ring light at the camera: ambient + Lambert
    skin = hit & (gid == scene.skin_id)
    if skin.any():
        tri = scene.faces[prim[skin]]
        wts = np.column_stack([1 - buv[skin, 0] - buv[skin, 1], buv[skin, 0], buv[skin, 1]])
        alb = np.einsum("nk,nkc->nc", wts, scene.colors[tri])
        fine = np.sin(p[skin] @ scene.skin_waves.T + scene.skin_phase).sum(axis=1) / np.sqrt(16.0)
        alb = alb * (1 + (0.05 if scene.texture == "weak" else 0.22) * np.tanh(fine)[:, None])
        col = alb * light[skin, None]
        if scene.specular > 0:
            col = col + scene.specular * cosang[skin, None] ** 40
        rgb[skin] = col
    table = hit & (gid == scene.table_id)
    if table.any():
        rgb[table] = scene.albedo_table(p[table]) * light[table, None]
    if len(scene.markers):
        # the exact sphere's silhouette where nothing farther than the sphere's surface hides it (the skin mesh's
        # voxelised marker blob around the sphere counts as the sphere)
        dist = np.linalg.norm(p[:, None, :] - scene.markers[None], axis=2)
        near = np.argmin(dist, axis=1)
        v = scene.markers[near] - origin
        miss = np.linalg.norm(v - np.sum(v * d, axis=1)[:, None] * d, axis=1)
        marker = hit & (dist[np.arange(len(t)), near] <= scene.radius + 1.5) & (miss <= scene.radius)
        rgb[marker] = 0.93 + 0.05 * cosang[marker, None]  # retro-reflective: nearly saturated
    img = rgb.reshape(h, w, 3) * 255.0
    if noise_sigma > 0:
        img = img + rng.normal(size=img.shape) * np.sqrt(noise_sigma**2 + 0.02 * np.clip(img, 0, None))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def simulate_capture(phantom, config: CaptureConfig | None = None, device="arcadis-varic",
                     tracker_from_base=None, tracker_from_ct=None, intrinsics: Intrinsics | None = None,
                     progress=None) -> Capture:
    """Render an orbital sweep of the gantry camera around ``phantom`` lying in the demo room.

    device : a :class:`carmnav.kinematics.Device` or its name; tracker_from_base : the C-arm base pose (default the
    demo's); tracker_from_ct : the phantom's pose (default the demo room's). progress : optional callable(i, n).
    """
    from carmnav.demo._room import default_room, demo_base_pose
    from carmnav.kinematics import load_device

    cfg = config or CaptureConfig()
    cfg.validate()
    dev = load_device(device) if isinstance(device, str) else device
    room = default_room(phantom)
    t_ct = room.tracker_from_ct if tracker_from_ct is None else np.asarray(tracker_from_ct, float)
    t_base = demo_base_pose() if tracker_from_base is None else np.asarray(tracker_from_base, float)
    k = intrinsics or default_intrinsics(cfg.width, cfg.height)
    q = np.tile(dev.home, (cfg.n_images, 1))
    q[:, 3] = cfg.lift_mm
    orbital_deg = np.linspace(*cfg.orbital_range_deg, cfg.n_images)
    q[:, 7] = np.radians(orbital_deg)
    q[:, 0] = dev.home[0] + cfg.cart_shift_mm_per_deg * orbital_deg
    if not np.all(dev.within_limits(q)):
        raise InputError(f"the orbital sweep {cfg.orbital_range_deg} deg (lift {cfg.lift_mm} mm) leaves the "
                         f"{dev.name} joint limits; narrow it")
    mount = gantry_mount(dev)
    poses = np.array([t_base @ dev.fk(qi) @ mount for qi in q])
    skin = phantom.skin_mesh().transformed(t_ct, "tracker")
    markers = (t_ct[:3, :3] @ phantom.markers_ct.T).T + t_ct[:3, 3]
    radius = phantom.config.marker_diameter_mm / 2
    scene = _Scene(skin, markers, radius, room.table_min_mm, room.table_max_mm, cfg.texture, cfg.seed,
                   cfg.specular)
    rng = np.random.default_rng(cfg.seed)
    uu, vv = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    rays = k.rays(np.column_stack([uu.ravel(), vv.ravel()]))
    images = []
    for i, pose in enumerate(poses):
        images.append(render_view(scene, k, pose, rng, cfg.noise_sigma, rays))
        if progress is not None:
            progress(i + 1, len(poses))
    tracked = np.array([_noisy(p, rng, cfg.tracker_sigma_mm, np.radians(cfg.tracker_sigma_deg)) for p in poses])
    return Capture(images, poses, tracked, k, markers, tuple(phantom.marker_ids), radius, t_ct, skin, q, cfg)


def _noisy(pose, rng, sigma_mm, sigma_rad):
    """The tracker's report: a small rotation (isotropic, sigma_rad per axis) and shift (sigma_mm per axis)."""
    out = pose.copy()
    out[:3, :3] = from_rotvec(rng.normal(size=3) * sigma_rad)[:3, :3] @ pose[:3, :3]
    out[:3, 3] = pose[:3, 3] + rng.normal(size=3) * sigma_mm
    return out
