"""Where the time of a joint move goes, from the key in the browser to the first frame drawn with the new pose.

    python scripts/scene_latency.py [--moves 6] [--detector frame|legacy|both] [--window 1100x720]
                                    [--ab double|threads2|nogrid|notransparent] [--variant NAME,...]

Serves the quick demo scene (the 2 mm phantom, as tests/scene/test_browser.py does), drives headless Chromium
(Debian's ``chromium`` and ``chromium-driver``, selenium, software WebGL) and moves the orbital slider with the
keyboard (End: 0 to 90 deg, as the browser test does; the server puts it back to 0 between moves), ``--moves``
times. Every stage is stamped on one clock, the wall clock of this machine in ms (the page's
``performance.timeOrigin + performance.now()``, the server's ``time.time()``), and printed as the median over the
moves, in ms after the keydown:

- page: the slider's GuiUpdateMessage handed to viser's websocket worker (``Worker.postMessage``);
- server: the message received by the websocket; the joint callback entered; the 3D update flushed; the first
  websocket window sent after it; the coarse DRR rendered, encoded and flushed;
- page: the first message from the worker after the key (the server's answer); the first animation frame that
  issued WebGL draw calls after it, its JavaScript time (three.js) and the read-back after it (which waits until
  the software rasterizer has drawn that frame: the frame's drawing time);
- the first frame drawn with the new pose (tests/scene/scene_probe.py, the browser test's probe). ``--detector
  legacy``: the earlier probe, an animation-frame loop of its own sampling the canvas (it can run before the
  renderer's callback in a frame and then sees the frame before); ``both``: the two on the same moves.

``--ab X`` alternates, move by move in the same page, the server's defaults and the variant X (``double``: both
faces of the see-through parts; ``threads2``: the coarse DRR on all numba threads; ``nogrid``: the floor grid
hidden; ``notransparent``: the see-through parts hidden, to see what they cost) and prints the medians of each side
by side, so that the load of other jobs on the machine hits both alike. ``--variant`` changes the whole run (the
same names, comma-separated). It also prints the load average (``os.getloadavg``) and the page's idle frame rate.
``--server``: only the server's part, without a browser (``SceneServer.refresh``, the DRR previews on one numba
thread and on all).
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "scene"))

from scene_probe import PROBE_JS  # noqa: E402  (the page-side probe the browser test uses too)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(cond, timeout_s: float = 30.0, step_s: float = 0.005, state=None):
    t0 = time.perf_counter()
    while True:
        v = cond()
        if v:
            return v
        if time.perf_counter() - t0 > timeout_s:
            raise SystemExit(f"timed out after {timeout_s} s" + (f": {state()}" if state else ""))
        time.sleep(step_s)


LEGACY_JS = r"""
window.__carmnavLegacy = () => {
  const W = 96, H = 64, probe = document.createElement('canvas'); probe.width = W; probe.height = H;
  const g = probe.getContext('2d', {willReadFrequently: true});
  const view = () => Array.from(document.querySelectorAll('canvas')).filter(c => c.width * c.height > 0)
      .sort((a, b) => b.width * b.height - a.width * a.height)[0];
  const sample = () => {
    g.clearRect(0, 0, W, H); g.drawImage(view(), 0, 0, W, H); return g.getImageData(0, 0, W, H).data;
  };
  const base = sample(), r = window.__carmnavLegacyMove = {samples: []};
  document.addEventListener('keydown', () => { r.key = performance.timeOrigin + performance.now(); },
                            {capture: true, once: true});
  function frame() {
    if (r.key !== undefined) {
      const t0 = performance.now(), px = sample(); r.samples.push(performance.now() - t0);
      let n = 0;
      for (let i = 0; i < px.length; i += 4)
        if (Math.max(Math.abs(px[i] - base[i]), Math.abs(px[i + 1] - base[i + 1]),
                     Math.abs(px[i + 2] - base[i + 2])) > 40) n++;
      if (n / (W * H) > 0.002) { r.scene = performance.timeOrigin + performance.now(); return; }
    }
    requestAnimationFrame(frame);
  }
  requestAnimationFrame(frame);
};
"""


def server_only(moves: int) -> None:
    """The server's part of a joint move without a browser: ``SceneServer.refresh`` (the 3D update and the texts)
    after an orbital change, and the coarse (1/16) and full (1/4) DRR previews on one numba thread and on all;
    medians of ``moves`` (at least 5) repetitions, ms."""
    import numba

    from carmnav.demo._stage_scene import demo_scene
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.scene._viser import SceneServer, _numba_threads

    model = demo_scene(make_phantom(0, PhantomConfig(spacing_mm=2.0)), quick=True)
    server = SceneServer(model, port=_free_port())
    n = max(5, moves)
    try:
        def timed(f):
            ts = []
            for i in range(n):
                model.set_joint(7, np.radians(5.0 + (i % 2)))
                t0 = time.perf_counter()
                f()
                ts.append(1000 * (time.perf_counter() - t0))
            return statistics.median(ts)

        out = {"refresh (3D update flushed, then the texts)": timed(lambda: server.refresh(None))}
        from viser import transforms as vtf

        from carmnav.scene._viser import _wxyz

        t = model.frames()["carm/source"]
        out["a frame's quaternion, Shepperd's method (_wxyz)"] = timed(lambda: _wxyz(t))
        out["a frame's quaternion, viser's SO3.from_matrix"] = timed(lambda: vtf.SO3.from_matrix(t[:3, :3]).wxyz)
        for level, factor in (("coarse", server.coarse_factor), ("full", server.full_factor)):
            for threads in (1, None):
                with _numba_threads(threads):
                    model.preview(factor)  # warm
                    out[f"{level} DRR render, {threads or numba.get_num_threads()} thread(s)"] = timed(
                        lambda factor=factor: model.preview(factor))
    finally:
        server.stop()
    print(f"load average {os.getloadavg()[0]:.2f}; the server's part, medians of {n}, ms:")
    for k, v in out.items():
        print(f"  {k:<48s} {v:7.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--moves", type=int, default=6)
    ap.add_argument("--detector", choices=("frame", "legacy", "both"), default="frame")
    ap.add_argument("--window", default="1100x720")
    ap.add_argument("--ab", choices=("", "double", "threads2", "nogrid", "notransparent"), default="")
    ap.add_argument("--variant", default="", help="comma-separated: notransparent, nogrid, double, threads2")
    ap.add_argument("--server", action="store_true", help="only the server's part, without a browser")
    args = ap.parse_args()
    if args.server:
        return server_only(args.moves)

    import viser.infra._infra as infra
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.keys import Keys

    from carmnav.demo._stage_scene import demo_scene
    from carmnav.phantom import PhantomConfig, make_phantom
    from carmnav.scene._viser import SceneServer

    stamps: dict[str, list] = {"recv": [], "send": []}

    orig_producer, orig_consumer = infra._message_producer, infra._message_consumer

    async def producer(websocket, buffer, client_id, backlog_done_message=None):
        if not getattr(websocket, "_carmnav_timed", False):
            websocket._carmnav_timed, send = True, websocket.send

            async def timed_send(data, *a, **k):
                await send(data, *a, **k)
                stamps["send"].append((1000 * time.time(), len(data)))

            websocket.send = timed_send
        await orig_producer(websocket, buffer, client_id, backlog_done_message)

    async def consumer(websocket, handle_message, message_class):
        def handle(m):
            stamps["recv"].append((1000 * time.time(), type(m).__name__))
            handle_message(m)
        await orig_consumer(websocket, handle, message_class)

    infra._message_producer, infra._message_consumer = producer, consumer

    variant = set(filter(None, args.variant.split(",")))

    class TimedServer(SceneServer):
        def _build_scene(self):
            sc = self.server.scene
            add = sc.add_mesh_simple

            def add_mesh(name, v, f, **kw):
                if "notransparent" in variant and kw.get("opacity") is not None:
                    kw["visible"] = False
                return add(name, v, f, **kw)

            sc.add_mesh_simple = add_mesh
            super()._build_scene()
            sc.add_mesh_simple = add
            if "nogrid" in variant:
                self.floor.remove()

        def _joint_moved(self, index, value_user):
            stamps.setdefault("enter", []).append(1000 * time.time())
            super()._joint_moved(index, value_user)

        def _preview(self, level):
            super()._preview(level)
            stamps.setdefault(f"preview_{level}", []).append(1000 * time.time())

    model = demo_scene(make_phantom(0, PhantomConfig(spacing_mm=2.0)), quick=True)
    server = TimedServer(model, port=_free_port(), see_through_side="double" if "double" in variant else "front",
                         coarse_threads=None if "threads2" in variant else 1)
    flush = server.server.flush

    def timed_flush():  # the first flush after the callback is entered is the 3D update's
        flush()
        stamps.setdefault("pose", []).append(1000 * time.time())

    server.server.flush = timed_flush
    profile = tempfile.mkdtemp(prefix="carmnav-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
              "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
              f"--window-size={args.window.replace('x', ',')}", "--enable-unsafe-swiftshader",
              "--use-angle=swiftshader"):
        opts.add_argument(a)
    driver = webdriver.Chrome(options=opts, service=Service("/usr/bin/chromedriver"))
    rows = []
    try:
        driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": PROBE_JS + LEGACY_JS})
        driver.get(server.url)
        _until(lambda: len(driver.find_elements("css selector", "[role=slider]")) >= 8, 60)
        _until(lambda: driver.execute_script("return window.__carmnavTimes.drawn !== undefined"), 60)
        time.sleep(1.0)
        fps = driver.execute_async_script(
            "const done = arguments[arguments.length - 1]; let n = 0; const t0 = performance.now();"
            "function f() { n++; if (performance.now() - t0 < 1000) requestAnimationFrame(f);"
            " else done(n / ((performance.now() - t0) / 1000)); } requestAnimationFrame(f);")
        orbital = driver.find_elements("css selector", "[role=slider]")[7]
        q0 = model.q.copy()

        def configure(on: bool) -> None:  # --ab: switch the server between its default and the variant
            if args.ab == "threads2":
                server.coarse_threads = None if on else 1
            elif args.ab == "nogrid":
                server.floor.visible = not on
                time.sleep(0.5)
            elif args.ab == "notransparent":
                for name, part in model.parts.items():
                    if part.opacity < 1 and name in server.meshes:
                        server.meshes[name].visible = not on
                time.sleep(0.5)
            elif args.ab == "double":
                side = "double" if on else "front"
                if server.see_through_side != side:  # the see-through meshes sent again with that side
                    server.see_through_side = side
                    for name, part in model.parts.items():
                        if part.opacity < 1 and name in server.meshes:
                            h = server.meshes[name]
                            server.meshes[name] = server.server.scene.add_mesh_simple(
                                h.name, h.vertices, h.faces, color=part.color, opacity=part.opacity, side=side,
                                cast_shadow=False, receive_shadow=False, visible=h.visible)
                    time.sleep(1.5)

        for i in range(args.moves):
            if args.ab:
                configure(i % 2 == 1)
            server.set_joints(q0)  # back to orbital 0 (sliders follow; the full preview): every move is 0 -> 90 deg
            time.sleep(1.0)
            for k in stamps:
                stamps[k].clear()
            n_pose, n_coarse = server.pose_updates, server.preview_updates["coarse"]
            if args.detector != "legacy":
                driver.execute_script("window.__carmnavArm()")
                _until(lambda: driver.execute_script("return window.__carmnavMove.ready"), 10)
            if args.detector != "frame":
                driver.execute_script("window.__carmnavLegacy()")
            orbital.send_keys(Keys.END)
            _until(lambda n_pose=n_pose, n_coarse=n_coarse: server.pose_updates > n_pose
                   and server.preview_updates["coarse"] > n_coarse)
            if args.detector == "legacy":
                mv = _until(lambda: driver.execute_script(
                    "const r = window.__carmnavLegacyMove; return r.scene !== undefined ? r : null"))
                mv = {"key_epoch": mv["key"], "scene_epoch": mv["scene"], "readback_ms": mv["samples"]}
            else:
                legacy = None
                if args.detector == "both":
                    legacy = _until(lambda: driver.execute_script(
                        "const r = window.__carmnavLegacyMove; return r.scene !== undefined ? r : null"))
                mv = _until(lambda: driver.execute_script(
                    "const r = window.__carmnavMove; return r.scene_ms !== undefined && r.drr_ms !== undefined ? "
                    "Object.assign({}, r, {base: null}) : null"),
                    state=lambda: str(driver.execute_script(
                        "return Object.assign({}, window.__carmnavMove, {base: null, now: performance.now(), "
                        "imgs: Array.from(document.querySelectorAll('img')).map(e => e.src.slice(-12)), "
                        "label: document.body.innerText.match(/DRR at[^\\n]*/)})"))
                    + f" server {server.preview_updates} q7 {server.model.q[7]:.3f}")
            time.sleep(server.settle_s + 0.7)  # the full preview, then quiet
            key = mv["key_epoch"]

            def first(name, after=key, key=key):
                xs = [s[0] if isinstance(s, (list, tuple)) else s for s in stamps.get(name, [])]
                xs = [x for x in xs if x >= after]
                return min(xs) - key if xs else float("nan")

            row = {"ab": i % 2 if args.ab else 0, "recv": first("recv"), "enter": first("enter"),
                   "pose": first("pose"),
                   "preview": first("preview_coarse"), "scene": mv["scene_epoch"] - key,
                   "scene_page": mv.get("scene_ms", float("nan"))}
            if args.detector == "both":
                row["legacy"] = legacy["scene"] - key
            row["send"] = first("send", after=key + row["enter"]) if row["enter"] == row["enter"] else float("nan")
            for k in ("post_ms", "msg_ms", "render_ms", "render_js_ms", "drr_ms", "frames_to_scene"):
                if k in mv:
                    row[k] = mv[k]
            rb = mv.get("readback_ms") or []
            row["readback"] = statistics.median(rb) if rb else float("nan")
            rows.append(row)
            print(f"move {i + 1}: " + ", ".join(f"{k} {v:.1f}" for k, v in row.items()), flush=True)
    finally:
        driver.quit()
        server.stop()
        shutil.rmtree(profile, ignore_errors=True)

    def med(k, ab=None):
        xs = [r[k] for r in rows if k in r and r[k] == r[k] and (ab is None or r["ab"] == ab)]
        return statistics.median(xs) if xs else float("nan")

    print(f"\nload average {os.getloadavg()[0]:.2f}; idle {fps:.0f} frames/s; detector {args.detector}; window "
          f"{args.window}; variant {args.variant or 'none'}; medians of "
          f"{len(rows)} moves, ms after the keydown:")
    names = [("post_ms", "page: GuiUpdateMessage to the websocket worker"), ("recv", "server: message received"),
             ("enter", "server: joint callback entered"), ("pose", "server: 3D update flushed"),
             ("send", "server: first websocket window sent after it"), ("msg_ms", "page: first message back"),
             ("render_ms", "page: first frame with draw calls after it (starts)"),
             ("render_js_ms", "page: that frame's JavaScript (three.js) time"),
             ("readback", "page: the detector's read-back (each)"),
             ("scene", "page: the first frame drawn with the new pose"),
             ("legacy", "page: ... as the earlier detector saw it (--detector both)"),
             ("frames_to_scene", "page: frames with draw calls from the message to it"),
             ("preview", "server: coarse DRR rendered and flushed"), ("drr_ms", "page: the coarse DRR image shown")]
    if args.ab:
        print(f"  {'':<58s} {'default':>8s} {args.ab:>8s}")
    for k, label in names:
        if med(k) != med(k):  # not measured in this run (the earlier detector's row without --detector both)
            continue
        print(f"  {label:<58s} {med(k, 0 if args.ab else None):8.1f}" + (f" {med(k, 1):8.1f}" if args.ab else ""))


if __name__ == "__main__":
    main()
