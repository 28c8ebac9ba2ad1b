"""The viser front end: serves a :class:`carmnav.scene.SceneModel` on 127.0.0.1 with joint sliders, a DRR preview
and the physics X-ray on request, ROI and view pickers, a Plan button (the ghost C-arm), the Guidance panel (the
moves in a collision-free joint order), draggable hands, the tracked C-arm from a tracker, and warnings.

viser works in metres; the model in mm: every position and vertex is scaled by 1e-3 here, and only here. All
browser tabs share one server-side state (the GUI handles are server-wide), so every tab sees the same scene.
"""

from __future__ import annotations

import contextlib
import io
import socket
import sys
import threading
import time

import numpy as np

from carmnav.errors import InputError
from carmnav.kinematics import IS_ANGLE, JOINT_KEYS, JOINT_NAMES, joints_from_user, joints_to_user
from carmnav.scene._model import COLORS, SCENE_VIEWS
from carmnav.scene._shapes import decimate

__all__ = ["SceneServer", "port_is_free", "next_free_port"]

M_PER_MM = 1e-3
PREVIEW_PX = 256  # the DRR panel's size; coarse previews are enlarged to it (nearest pixel)


def port_is_free(host: str, port: int) -> bool:
    """Whether a server can listen on (host, port) now (SO_REUSEADDR as asyncio's servers set it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def next_free_port(host: str, port: int, tries: int = 200) -> int | None:
    """The first free port after ``port`` (None if the next ``tries`` are all taken)."""
    for p in range(port + 1, min(port + 1 + tries, 65536)):
        if port_is_free(host, p):
            return p
    return None


def _wxyz(t: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z), w >= 0, of the rotation of ``t`` ((4, 4) or (3, 3)), by Shepperd's method
    (the largest of 1 + trace and the diagonal terms as pivot: no loss of precision near any angle). About
    0.01 ms, where viser's ``SO3.from_matrix`` takes 0.05 (``scripts/scene_latency.py --server``), on every moved
    frame of every joint move."""
    r = np.asarray(t, dtype=float)[:3, :3]
    r00, r11, r22 = r[0, 0], r[1, 1], r[2, 2]
    k = int(np.argmax((r00 + r11 + r22, r00, r11, r22)))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + r00 + r11 + r22, 0.0))
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 + r11 - r00 - r22, 0.0))
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = 2.0 * np.sqrt(max(1.0 + r22 - r00 - r11, 0.0))
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    q = np.asarray(q) / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def _to_rgb(image: np.ndarray | None, size: int = PREVIEW_PX) -> np.ndarray:
    """A line-integral image as uint8 RGB (size, size): 0 black, the image's maximum white (bone bright)."""
    if image is None:
        return np.zeros((size, size, 3), np.uint8)
    img = np.asarray(image, dtype=float)
    top = float(np.max(img)) if img.size else 0.0
    g = np.clip(img / top, 0, 1) if top > 0 else np.zeros_like(img)
    ry, rx = max(1, size // g.shape[0]), max(1, size // g.shape[1])
    g = np.repeat(np.repeat(g, ry, axis=0), rx, axis=1)
    return np.repeat((255 * g).astype(np.uint8)[..., None], 3, axis=2)


@contextlib.contextmanager
def _numba_threads(n: int | None):
    """Run the DRR kernels of this thread on at most ``n`` numba threads (None: all). ``numba.set_num_threads`` is
    per calling thread, so other threads keep theirs."""
    if n is None:
        yield
        return
    import numba

    prev = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(n), prev)))
    try:
        yield
    finally:
        numba.set_num_threads(prev)


class SceneServer:
    """A running viser server showing ``model``.

    port, host : where to listen (default 127.0.0.1); a port in use raises InputError naming the next free one.
    coarse_factor, full_factor : preview downsampling while a joint moves and after it settles (``settle_s``).
    Counters and timings for tests and the CLI: ``pose_updates``, ``preview_updates`` (coarse, full),
    ``last_pose_s``, ``last_preview_s``, ``preview_s`` (the last of each level), ``xray_updates`` and ``xray_s``
    (the physics X-ray), ``motion_updates`` and ``motion_s`` (the path check, :meth:`update_motion`),
    ``tracker_updates`` and ``tracked_age_s`` (:meth:`follow`). ``url`` is the page's address.
    ``stop()`` shuts it down. environment_map : a viser HDRI preset name for image-based lighting, or None (the
    default): plain directional lights, because the browser prefilters the HDRI before it draws the first mesh,
    which took about 9 s of the page's 13 s in software WebGL (docs/scene.md, "Page-ready time").
    max_faces : a part with more triangles is sent decimated to at most this many (``carmnav.scene.decimate``,
    vertex clustering; the model keeps the full mesh for its checks); ``decimated`` lists {part: (faces before,
    after, cell mm)}.
    see_through_side : the faces drawn of the see-through parts (skin, cone, ROI box, ghost and tracked C-arms):
    "front" (the default: one translucent layer, the side facing the camera) or "double" (both layers: three.js
    then draws each such part twice, back faces then front ones, which made the frame of a joint move slower to
    draw in software WebGL; docs/scene.md, "Joint-move latency").
    coarse_threads : numba threads of the coarse preview (default 1: at 1/16 of the detector one thread renders it
    in about 1 ms where two took about 7, and the other core stays free for the browser drawing the move); None:
    all. The full preview uses all.
    """

    def __init__(self, model, port: int = 8080, host: str = "127.0.0.1", coarse_factor: int = 16,
                 full_factor: int = 4, settle_s: float = 0.3, verbose: bool = False,
                 environment_map: str | None = None, max_faces: int = 30000, see_through_side: str = "front",
                 coarse_threads: int | None = 1):
        import viser

        if not 0 < int(port) < 65536:
            raise InputError(f"port must be in 1..65535, got {port}")
        if see_through_side not in ("front", "double"):
            raise InputError(f"see_through_side must be 'front' or 'double', got {see_through_side!r}")
        if not port_is_free(host, port):
            nxt = next_free_port(host, port)
            hint = f"; try --port {nxt}" if nxt else ""
            raise InputError(f"port {port} on {host} is in use{hint}")
        self.model = model
        self.coarse_factor, self.full_factor, self.settle_s = coarse_factor, full_factor, settle_s
        self.lock = threading.RLock()
        self.pose_updates = 0
        self.preview_updates = {"coarse": 0, "full": 0}
        self.last_pose_s = 0.0
        self.last_preview_s = 0.0
        self.preview_s = {"coarse": 0.0, "full": 0.0}
        self.preview_image = None
        self.xray_image, self.xray_updates, self.xray_s = None, 0, 0.0
        self.motion_updates, self.motion_s, self.motion_error, self._motion_gen = 0, 0.0, None, 0
        self._motion_lock, self._motion_pending, self._motion_worker = threading.Lock(), False, None
        self._env, self._env_key, self._stopping = None, None, False
        self._timer: threading.Timer | None = None
        import carmnav.guidance  # noqa: F401  (imported now, not on the first joint move after a plan)
        with contextlib.redirect_stdout(sys.stdout if verbose else io.StringIO()):  # viser's banner
            self.server = viser.ViserServer(host=host, port=int(port), verbose=verbose)
        if self.server.get_port() != int(port):  # lost a race for the port: viser moved on by itself
            got = self.server.get_port()
            self.server.stop()
            raise InputError(f"port {port} on {host} is in use; try --port {got}")
        self.host, self.port = host, int(port)
        self.environment_map = environment_map
        self.max_faces = int(max_faces)
        self.see_through_side, self.coarse_threads = see_through_side, coarse_threads
        self.decimated = {}
        self.url = f"http://{host}:{self.port}"
        self._build_scene()
        self._build_gui()
        self.refresh(preview="full")
        if model.plan_dict is not None:  # a session's plan: check its path now
            self.request_motion()

    # --- scene ---------------------------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.configure_environment_map(self.environment_map)  # None: no HDRI to prefilter (see the class docstring)
        sc.configure_default_lights(True, cast_shadow=False)
        self.frames = {}
        frames = self.model.frames()
        names = set(frames) | {p.frame for p in self.model.parts.values()}  # ghost/tracked ones start hidden
        for group in ("carm", "ghost", "tracked", "hand"):
            sc.add_frame(f"/{group}", show_axes=False)
        for name in sorted(names):
            if name == "tracker":
                continue
            self.frames[name] = sc.add_frame(f"/{name}", show_axes=False, visible=name in frames)
        self.meshes = {}
        for part in self.model.parts.values():
            node = part.name.rsplit("/", 1)[-1]
            path = f"/{node}" if part.frame == "tracker" else f"/{part.frame}/{node}"
            v, f, cell = decimate(part.vertices_mm, part.faces, self.max_faces)
            if cell > 0:
                self.decimated[part.name] = (len(part.faces), len(f), cell)
            self.meshes[part.name] = sc.add_mesh_simple(
                path, v * M_PER_MM, f, color=part.color, opacity=None if part.opacity >= 1 else part.opacity,
                side=self.see_through_side if part.opacity < 1 else "front",
                cast_shadow=False, receive_shadow=False)  # shadows cost much in software WebGL; a room needs none
        self.point_handles = {}
        for pc in self.model.point_clouds.values():
            path = f"/{pc.name}" if pc.frame == "tracker" else f"/{pc.frame}/{pc.name}"
            colors = pc.colors if pc.colors is not None else COLORS["points"]
            self.point_handles[pc.name] = sc.add_point_cloud(path, pc.points_mm * M_PER_MM, colors,
                                                             point_size=0.004, point_shape="circle")
        self.floor = sc.add_grid("/floor", width=8.0, height=8.0, cell_size=0.5, plane="xy")
        self.hand_controls = []
        for i, h in enumerate(self.model.hands):
            ctl = sc.add_transform_controls(f"/hand_control/{i}", scale=0.25, disable_rotations=True,
                                            position=h.p0_mm * M_PER_MM)
            ctl.on_update(lambda _e, i=i, ctl=ctl: self._hand_moved(i, ctl))
            self.hand_controls.append(ctl)
        centre = self.model.tracker_from_source()[:3, 3] * M_PER_MM
        self.server.initial_camera.look_at = centre + [0.0, 0.0, 0.25]
        self.server.initial_camera.position = centre + [1.9, -1.7, 1.2]
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    def _pose_frames(self) -> None:
        """Send the frames' poses; a frame whose transform is the one last sent is skipped before any conversion
        (viser would drop the equal values anyway, after converting them)."""
        frames = self.model.frames()
        sent = self.__dict__.setdefault("_sent_poses", {})
        for name, handle in self.frames.items():
            t = frames.get(name)
            if t is None:
                handle.visible = False
                continue
            if name not in sent or not np.array_equal(sent[name], t):
                handle.position = t[:3, 3] * M_PER_MM
                handle.wxyz = _wxyz(t)
                sent[name] = np.array(t, dtype=float)
            handle.visible = True
        hit = any(self.model.hands_in_beam())
        self.meshes["cone"].color = COLORS["cone_hit"] if hit else COLORS["cone_clear"]

    # --- GUI -------------------------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, m = self.server.gui, self.model
        dev = m.device
        lo, hi, q = joints_to_user(dev.lower), joints_to_user(dev.upper), joints_to_user(m.q)
        self.sliders = []
        with gui.add_folder("Joints (mm, deg)"):
            for i, key in enumerate(JOINT_KEYS):
                step = 0.5 if IS_ANGLE[i] else 1.0
                s = gui.add_slider(key, min=float(lo[i]), max=float(hi[i]), step=step, initial_value=float(q[i]),
                                   hint=f"{JOINT_NAMES[i]}: {lo[i]:g} .. {hi[i]:g} {key.rsplit('_', 1)[1]}")
                s.on_update(lambda _e, i=i, s=s: self._joint_moved(i, s.value))
                self.sliders.append(s)
        with gui.add_folder("DRR preview"):
            self.preview_handle = gui.add_image(_to_rgb(None), label="DRR at the live pose", format="png")
            self.xray_button = gui.add_button("X-ray (physical exposure)")
            self.xray_button.on_click(lambda _e: self._xray())
        with gui.add_folder("Plan"):
            names = m.roi_names()
            self.roi_dropdown = gui.add_dropdown("ROI", options=names or ["(no labels)"],
                                                 initial_value=m.roi_name if m.roi_name in names else
                                                 (names[0] if names else "(no labels)"), disabled=not names)
            self.roi_dropdown.on_update(lambda _e: self._roi_picked())
            self.view_dropdown = gui.add_dropdown("view", options=list(SCENE_VIEWS), initial_value="ap")
            axis0 = m.bullseye_axis_ct
            self.axis_input = gui.add_vector3(
                "bull's-eye axis (CT)", initial_value=(0.0, 0.0, 0.0) if axis0 is None else tuple(map(float, axis0)),
                step=0.01, hint="the bullseye view's beam direction in the CT frame (RAS), e.g. a screw hole's axis; "
                "0, 0, 0: the ROI's own AP axis")
            self.plan_button = gui.add_button("Plan", disabled=not names)
            self.plan_button.on_click(lambda _e: self.plan(wait_motion=False))
            self.clear_button = gui.add_button("Clear plan")
            self.clear_button.on_click(lambda _e: self.clear_plan())
            self.plan_text = gui.add_markdown("No plan yet." if m.ghost_q is None else "Plan loaded from the session.")
        with gui.add_folder("Guidance"):
            self.guidance_text = gui.add_markdown("")
        with gui.add_folder("Warnings"):
            self.warnings_text = gui.add_markdown("")

    def _guidance_state(self):
        """(state, message): the guidance state (carmnav.guidance.Guide) from the followed tracker's newest frame
        (the simulated one too: its noise, latency and occlusions show), else from the sliders' joints."""
        try:
            if getattr(self, "_tracker", None) is not None:
                frame, now = getattr(self, "_last_frame", (None, 0.0))
                if frame is None:
                    return None, "STOP: no tracking data"
                st = self.model.guidance_state(frame, now)
            else:
                st = self.model.guidance_state()
        except InputError as e:  # a session plan for another device, ...
            return None, f"No guidance: {e}"
        return st, None if st is None else st.message

    def _texts(self) -> None:
        st, msg = self._guidance_state()
        m = self.model
        if m.ghost_q is None:
            self.guidance_text.content = "No target: press Plan."
        elif st is None:
            self.guidance_text.content = f"**{msg}**" if msg else "The plan has no reachable joint targets."
        elif st.status != "move":
            self.guidance_text.content = f"**{st.message}**"
        else:
            self.guidance_text.content = (f"**{st.message}**\n\n{self._order_text()}\n\nRemaining moves (in that "
                                          "order):\n\n" + "\n".join(f"- {mv.joint}: {mv.remaining:+.1f} {mv.unit}"
                                                                    for mv in st.moves if not mv.within))
        w = m.warnings()
        self.warnings_text.content = "\n".join(f"- {x}" for x in w) if w else "none"

    def _order_text(self) -> str:
        """The Guidance panel's line on the joint order (``SceneModel.update_motion``: carmnav.motion.plan_order)."""
        from carmnav.kinematics import JOINT_KEYS as keys

        m, op = self.model, self.model.order_plan
        moving = [keys[j] for j in m.guide_order()]
        if op is None:
            return ("Joint order: base first (" + ", ".join(moving) + "); "
                    + (self.motion_error or "the path is being checked for collisions ..."))
        stale = "" if np.allclose(m.motion_from_q, m.q) else " (checked from where the joints last settled)"
        if op.order is None:
            return (f"**No collision-free joint order: {op.reason}.** The moves below are base first and NOT "
                    f"collision-free{stale}.")
        base = m.base_first_check
        note = "" if base is None or base.clear else f"; the base-first order would collide ({base.message()})"
        return (f"Joint order, collision-free with a {op.check.margin_mm:g} mm margin ({op.check.message()}): "
                + ", ".join(moving) + note + stale + ".")

    # --- events ----------------------------------------------------------------------------------------------------
    def refresh(self, preview: str | None = "coarse") -> None:
        """Re-pose the scene from the model; then render the preview ("coarse", "full" or None).

        In the order the user needs them: the 3D update (the frames' poses, the cone's colour) is sent first, as one
        websocket batch (``last_pose_s``: its time), then the panels' texts, then the preview, so neither the texts
        nor the DRR delays the frame that shows the move."""
        with self.lock:
            t0 = time.perf_counter()
            with self.server.atomic():
                self._pose_frames()
            self.server.flush()
            self.last_pose_s = time.perf_counter() - t0
            with self.server.atomic():
                self._texts()
            self.server.flush()
            self.pose_updates += 1
            if preview:
                self._preview(preview)

    def _preview(self, level: str) -> None:
        t0 = time.perf_counter()
        with _numba_threads(self.coarse_threads if level == "coarse" else None):
            img = self.model.preview(self.coarse_factor if level == "coarse" else self.full_factor)
        self.preview_image = img
        self.preview_handle.image = _to_rgb(img)
        self.preview_handle.label = f"DRR at the live pose ({level})"
        self.server.flush()
        self.preview_updates[level] += 1
        self.last_preview_s = self.preview_s[level] = time.perf_counter() - t0

    def _joint_moved(self, index: int, value_user: float) -> None:
        with self.lock:
            user = joints_to_user(self.model.q)
            user[index] = float(value_user)
            v = float(joints_from_user(user)[index])  # the one conversion of the joint vector
            if np.isclose(self.model.q[index], v, rtol=0, atol=1e-12):
                return
            self.model.set_joint(index, v)
            self._drive_tracker()
            self.refresh("coarse")
            self._schedule_full()

    def _drive_tracker(self) -> None:
        if getattr(self, "_drive", False):
            self._tracker.set_joints(self.model.q, time.monotonic() - self._tracker_t0)

    def _schedule_full(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._timer = threading.Timer(self.settle_s, self._settled)
        self._timer.daemon = True
        self._timer.start()

    def _preview_locked(self, level: str) -> None:
        with self.lock:
            self._preview(level)

    def _settled(self) -> None:
        """The joints (or a hand) have been still for ``settle_s``: the full preview, then the path check."""
        self._preview_locked("full")
        self.request_motion()

    def update_motion(self) -> None:
        """Check the moves from the live joints to the plan for collisions (``SceneModel.plan_motion``:
        carmnav.motion.plan_order, a second to several on 2 cores) and show the order in the Guidance panel and its
        warnings. Runs in the caller's thread, one check at a time, without holding the scene's lock while it
        samples (sliders stay live); a result overtaken by a newer request or plan is dropped. The room
        (``environment_from_scene``) is built again only when the plan, the hands or the table changed."""
        with self._motion_lock:
            with self.lock:
                self._motion_gen += 1
                gen, q = self._motion_gen, self.model.q.copy()
                try:
                    target = self.model.guidance_target_q() if self.model.plan_dict is not None else None
                    if target is None:
                        self.model.set_motion(None, None, None)
                        return
                    env = self._environment()
                except (ImportError, InputError) as e:  # python-fcl missing, a plan for another device
                    self.model.set_motion(None, None, None)
                    self.motion_error = (f"no collision check ({e}; pip install 'carmnav[motion]')"
                                         if isinstance(e, ImportError) else f"no collision check: {e}")
                    self.refresh(preview=None)
                    return
            t0 = time.perf_counter()
            try:
                res, err = self.model.plan_motion(q, target, env), None
            except InputError as e:  # joints outside the limits, ...
                res, err = None, f"no collision check: {e}"
            with self.lock:
                if gen != self._motion_gen or self._stopping:  # overtaken, or the server is going down
                    return
                self.motion_error = err
                self.model.set_motion(*((None, None, None) if res is None else (q, *res)))
                self.motion_updates += 1
                self.motion_s = time.perf_counter() - t0
                self.refresh(preview=None)

    def _environment(self):
        """The room of the path check (``carmnav.motion.environment_from_scene``), kept while the plan, the hands
        and the table stay the same (the skin's collision mesh is the slow part)."""
        from carmnav.motion import environment_from_scene

        m = self.model
        key = (id(m.plan_dict), id(m.table), tuple(tuple(np.round(h.p0_mm, 6)) for h in m.hands),
               tuple(id(m.parts.get(n)) for n in ("skin", "appearance")))
        if self._env_key != key:
            self._env, self._env_key = environment_from_scene(m), key
        return self._env

    def request_motion(self) -> None:
        """:meth:`update_motion` in a background thread; requests made while one runs are merged into one more
        check afterwards (from the joints of that moment)."""
        with self.lock:
            self._motion_pending = True
            if self._motion_worker is not None and self._motion_worker.is_alive():
                return

            def work():
                while True:
                    with self.lock:
                        if not self._motion_pending or self._stopping:
                            self._motion_worker = None
                            return
                        self._motion_pending = False
                    self.update_motion()

            self._motion_worker = threading.Thread(target=work, daemon=True, name="carmnav-scene-motion")
            self._motion_worker.start()

    def _hand_moved(self, index: int, ctl) -> None:
        with self.lock:
            self.model.set_hand(index, np.asarray(ctl.position) / M_PER_MM)
            self.refresh(preview=None)
            if self.model.plan_dict is not None:
                self._schedule_full()  # the hand is an obstacle of the path check

    def _roi_picked(self) -> None:
        with self.lock:
            name = self.roi_dropdown.value
            if name in self.model.roi_names():
                self.model.set_roi(name)
                part = self.model.parts["roi"]
                self.meshes["roi"] = self.server.scene.add_mesh_simple(
                    "/ct/roi", part.vertices_mm * M_PER_MM, part.faces, color=part.color, opacity=part.opacity,
                    side=self.see_through_side, cast_shadow=False, receive_shadow=False)

    def set_joints(self, q) -> None:
        """Set the live joints (8,), mm and rad, from code (a tracker, a test): sliders follow."""
        with self.lock:
            self.model.set_joints(q)
            self._drive_tracker()
            for s, v in zip(self.sliders, joints_to_user(self.model.q), strict=True):
                s.value = float(v)
            self.refresh("full")
        self.update_motion()

    def plan(self, wait_motion: bool = True) -> None:
        """Run the planner for the picked ROI and view; show the ghost and the moves (or why it failed); then the
        path check (:meth:`update_motion`; in the background when ``wait_motion`` is False, as the button does)."""
        with self.lock:
            self.plan_button.disabled = True
            try:
                t0 = time.perf_counter()
                axis = np.asarray(self.axis_input.value, dtype=float)
                self.model.bullseye_axis_ct = axis if np.linalg.norm(axis) > 1e-9 else None
                plan = self.model.run_plan(self.view_dropdown.value)
                self.plan_text.content = (f"{self.view_dropdown.value} of {self.model.roi_name}: mode {plan.mode}, "
                                          f"source {plan.distance_mm:.0f} mm from the ROI, tilt "
                                          f"{np.degrees(plan.tilt_rad):.1f} deg ({time.perf_counter() - t0:.2f} s)")
                if self.model.ghost_q is None:
                    self.plan_text.content += "; the device cannot reach it"
            except InputError as e:
                self.plan_text.content = f"No plan: {e}"
            finally:
                self.plan_button.disabled = False
            self.refresh(preview=None)
        if wait_motion:
            self.update_motion()
        else:
            self.request_motion()

    def clear_plan(self) -> None:
        """Remove the ghost, the guidance target and its path check."""
        with self.lock:
            self._motion_gen += 1  # a path check still running is for the old plan
            self.model.clear_plan()
            self.plan_text.content = "No plan yet."
            self.refresh(preview=None)

    def _xray(self) -> None:
        """Show a physical exposure (``SceneModel.xray``: carmnav.xray's spectrum, beam hardening, scatter, detector)
        at the live pose: its flat-field-corrected log image, bone bright as in the DRR. The first press also splits
        the CT into materials and loads the spectrum (kept for the next ones)."""
        t0 = time.perf_counter()
        shot = self.model.xray(self.full_factor)  # seconds: not under the lock, the sliders stay live
        if shot is None or self._stopping:
            return
        with self.lock:
            self.xray_image = shot.log
            self.preview_handle.image = _to_rgb(shot.log)
            s = shot.model.spectrum
            self.preview_handle.label = (f"X-ray ({s.kvp:g} kVp, {shot.model.mas:g} mAs, {shot.model.detector.name}, "
                                         "scatter and grid), log image")
            self.server.flush()
            self.xray_updates += 1
            self.xray_s = time.perf_counter() - t0

    def follow(self, tracker, period_s: float = 1 / 30, drive: bool = False, max_age_s: float = 0.5) -> None:
        """Show the C-arm as ``tracker`` (a :class:`carmnav.tracking.Tracker`: ``latest(now_s)``) reads it, as the
        green "tracked" C-arm, polled every ``period_s`` in a background thread (``carmnav.tracking.read_carm``;
        an incomplete reading hides it and lists its problems under Warnings). The tracker's clock is its
        ``now()`` when it has one (OpenIGTLink: Unix time), else the seconds since this call. A frame older than
        ``max_age_s`` (s) is stale: the tracked C-arm is hidden (never frozen as the current pose) and a warning
        says how old the newest pose is and, when the tracker has a ``status()``, why (the lost connection).
        ``drive``: the tracker is a simulator (``set_joints(q, t_s)``) whose C-arm follows the sliders, so the
        tracked pose shows its noise, latency and dropouts."""
        from carmnav.tracking import read_carm

        t0 = time.monotonic()
        clock = getattr(tracker, "now", None) or (lambda: time.monotonic() - t0)
        self._tracker, self._tracker_t0, self._drive = tracker, t0, drive
        self.tracker_clock = clock
        if drive:
            tracker.set_joints(self.model.q, 0.0)
        self._follow_stop = threading.Event()
        self.tracker_updates, self.tracked_age_s = 0, None

        def loop():
            prev = None
            while not self._follow_stop.wait(period_s):
                now = clock()
                frame = tracker.latest(now)
                why = tracker.status() if hasattr(tracker, "status") else None
                with self.lock:
                    self._last_frame = (frame, now)
                    if frame is None:
                        self.tracked_age_s = None
                        self.model.set_tracked(None, ["no tracker frame yet" + (f" ({why})" if why else "")])
                    elif now - frame.timestamp_s > max_age_s:
                        self.tracked_age_s = now - frame.timestamp_s
                        self.model.set_tracked(None, [f"stale: the newest pose is {self.tracked_age_s:.1f} s old "
                                                      f"(more than {max_age_s:g} s); the tracked C-arm is hidden"
                                                      + (f" ({why})" if why else "")])
                    else:
                        self.tracked_age_s = now - frame.timestamp_s
                        r = read_carm(frame, self.model.device, self.model.tracker_from_base, previous_q=prev)
                        prev = r.q if r.complete else prev
                        self.model.set_tracked(r.q if r.complete else None, r.problems)
                    self.tracker_updates += 1
                    self.refresh(preview=None)

        self._follow_thread = threading.Thread(target=loop, daemon=True, name="carmnav-scene-tracker")
        self._follow_thread.start()

    def stop(self) -> None:
        """Stop the server (and a pending preview, a path check's next round, a tracker poll)."""
        self._stopping = True
        if self._timer is not None:
            self._timer.cancel()
        if getattr(self, "_follow_stop", None) is not None:
            self._follow_stop.set()
            self._follow_thread.join(timeout=2.0)
        self.server.stop()
