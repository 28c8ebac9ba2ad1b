"""The page-side probe of the scene's browser timings (tests/scene/test_browser.py, scripts/scene_latency.py).

``PROBE_JS`` is installed before the page loads (``Page.addScriptToEvaluateOnNewDocument``). It stamps times in
ms on the page's clock (``performance.now()``, ms since navigation start; ``*_epoch`` values add
``performance.timeOrigin``, the wall clock, to compare with the server's ``time.time()``). It leaves the WebGL
context as viser makes it and reads the 3D view back only right after an animation-frame callback that issued WebGL
draw calls (three.js's render), when the drawing buffer holds that very frame: one ``readPixels`` of the whole view,
which waits until the (software) rasterizer has really drawn the frame, so a stamp taken after it is when the frame
existed, not when its commands were issued, and the first such frame that differs is the first frame drawn with
the new pose (an earlier probe sampled the canvas in its own animation-frame callback, which can run before the
renderer's in the same frame and then sees the frame before). Pixels are compared on a grid of 96 x 64. The
read-back blocks the page's main thread while the frame is drawn, so a DRR image that arrives meanwhile is shown
(and stamped) after it: the DRR times are upper bounds.

- ``window.__carmnavTimes``: ``controls`` (8 sliders in the page) and ``drawn`` (the first rendered frame with more
  than 2 % of non-white opaque pixels).
- ``window.__carmnavArm()``: arms one joint-move measurement; it waits for a rendered frame to sample the view
  before the key (``window.__carmnavMove.ready`` becomes true; the renderer draws at least once a second). The
  next keydown starts the clock; ``window.__carmnavMove`` then gets, in ms after the keydown: ``post_ms`` (the
  slider's message handed to viser's websocket worker), ``msg_ms`` (the first message from the worker after that:
  the server's answer), ``render_ms`` and ``render_js_ms`` (the first frame with draw calls after it, and its
  JavaScript time), ``scene_ms`` (the end of the read-back of the first frame that differs from the view before
  the key in more than 0.2 % of the sampled pixels: the first frame drawn with the new pose),
  ``frames_to_scene`` (rendered frames from the message to it), ``readback_ms`` (each read-back's duration),
  ``drr_src_ms`` / ``drr_ms`` (the DRR panel's image replaced / loaded) and ``level`` ("coarse" or "full", the
  panel's label then).
"""

from __future__ import annotations

PROBE_JS = r"""
(() => {
  const epoch = () => performance.timeOrigin + performance.now();
  const GW = 96, GH = 64;  // the sampling grid
  const contexts = [];
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, attrs) {
    const ctx = getContext.call(this, kind, attrs);
    if (ctx && (kind === 'webgl' || kind === 'webgl2') && !contexts.includes(ctx)) contexts.push(ctx);
    return ctx;
  };
  let draws = 0;
  for (const P of [WebGLRenderingContext.prototype, WebGL2RenderingContext.prototype])
    for (const name of ['drawArrays', 'drawElements', 'drawArraysInstanced', 'drawElementsInstanced',
                        'drawRangeElements']) {
      const f = P[name];
      if (f) P[name] = function () { draws++; return f.apply(this, arguments); };
    }
  function viewContext() {  // the largest WebGL canvas: the 3D view
    let best = null;
    for (const g of contexts)
      if (g.canvas.width * g.canvas.height > 0 && (!best || g.canvas.width * g.canvas.height >
                                                   best.canvas.width * best.canvas.height)) best = g;
    return best;
  }
  let buf = null;
  function sample() {  // the view's drawing buffer now, on the grid (RGBA, GW x GH), or null
    const g = viewContext();
    if (!g) return null;
    const w = g.drawingBufferWidth, h = g.drawingBufferHeight;
    if (!buf || buf.length !== w * h * 4) buf = new Uint8Array(w * h * 4);
    const isGL2 = typeof WebGL2RenderingContext !== 'undefined' && g instanceof WebGL2RenderingContext;
    const bound = g.getParameter(isGL2 ? g.READ_FRAMEBUFFER_BINDING : g.FRAMEBUFFER_BINDING);
    if (bound !== null) g.bindFramebuffer(isGL2 ? g.READ_FRAMEBUFFER : g.FRAMEBUFFER, null);
    g.readPixels(0, 0, w, h, g.RGBA, g.UNSIGNED_BYTE, buf);
    if (bound !== null) g.bindFramebuffer(isGL2 ? g.READ_FRAMEBUFFER : g.FRAMEBUFFER, bound);
    const out = new Uint8Array(GW * GH * 4);
    for (let j = 0; j < GH; j++) {
      const y = Math.floor((j + 0.5) * h / GH);
      for (let i = 0; i < GW; i++) {
        const s = 4 * (y * w + Math.floor((i + 0.5) * w / GW)), d = 4 * (j * GW + i);
        out[d] = buf[s]; out[d + 1] = buf[s + 1]; out[d + 2] = buf[s + 2]; out[d + 3] = buf[s + 3];
      }
    }
    return out;
  }
  function drawnFraction(px) {  // opaque pixels that are not white
    let n = 0;
    for (let i = 0; i < px.length; i += 4)
      if (px[i + 3] > 128 && Math.max(255 - px[i], 255 - px[i + 1], 255 - px[i + 2]) > 30) n++;
    return n / (GW * GH);
  }
  function changedFraction(a, b) {
    let n = 0;
    for (let i = 0; i < a.length; i += 4)
      if (Math.max(Math.abs(a[i] - b[i]), Math.abs(a[i + 1] - b[i + 1]), Math.abs(a[i + 2] - b[i + 2]),
                   Math.abs(a[i + 3] - b[i + 3])) > 40) n++;
    return n / (GW * GH);
  }
  const t = window.__carmnavTimes = {};
  let move = null;
  // after every animation-frame callback that drew: page ready, and the armed move's frames
  function afterRender(start, jsMs) {
    if (t.drawn === undefined) {
      const px = sample();
      if (px && drawnFraction(px) > 0.02) t.drawn = performance.now();
    }
    const r = move;
    if (!r || r.scene_ms !== undefined) return;
    if (!r.base) { r.base = sample(); r.ready = r.base !== null; return; }
    if (r.key === undefined || r.msg === undefined) return;
    if (r.render_ms === undefined) { r.render_ms = start - r.key; r.render_js_ms = jsMs; }
    r.frames_to_scene++;
    const t0 = performance.now(), px = sample(), t1 = performance.now();
    r.readback_ms.push(t1 - t0);
    if (px && changedFraction(px, r.base) > 0.002) { r.scene_ms = t1 - r.key; r.scene_epoch = epoch(); }
  }
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((ts) => {
    const d0 = draws, start = performance.now();
    cb(ts);
    if (draws > d0) afterRender(start, performance.now() - start);
  });
  function ready() {
    if (t.controls === undefined && document.querySelectorAll('[role=slider]').length >= 8)
      t.controls = performance.now();
    if (t.controls === undefined) setTimeout(ready, 20);
  }
  setTimeout(ready, 20);
  // viser's websocket lives in a worker: stamp the messages to it and from it
  const NativeWorker = window.Worker;
  window.Worker = class extends NativeWorker {
    constructor(...a) {
      super(...a);
      this.addEventListener('message', () => {
        const r = move;
        if (r && r.post !== undefined && r.msg === undefined) { r.msg = performance.now(); r.msg_ms = r.msg - r.key; }
      });
    }
    postMessage(...a) {
      const r = move;
      if (r && r.key !== undefined && r.post === undefined) { r.post = performance.now(); r.post_ms = r.post - r.key; }
      return super.postMessage(...a);
    }
  };
  function drrImg() { return Array.from(document.querySelectorAll('img')).find(e => e.src.startsWith('blob:')); }
  window.__carmnavArm = () => {
    const r = move = window.__carmnavMove = {ready: false, frames_to_scene: 0, readback_ms: []};
    const img0 = drrImg(), src0 = img0 ? img0.src : '';
    document.addEventListener('keydown', () => { r.key = performance.now(); r.key_epoch = epoch(); },
                              {capture: true, once: true});
    // the DRR panel: its image address polled from the key on
    const seen = () => {
      const img = drrImg();
      if (r.key === undefined || r.drr_src_ms !== undefined || !img || img.src === src0) return false;
      r.drr_src_ms = performance.now() - r.key;
      r.level = document.body.innerText.includes('(coarse)') ? 'coarse' : 'full';
      const done = () => { r.drr_ms = performance.now() - r.key; };
      if (img.complete && img.naturalWidth) done(); else img.addEventListener('load', done, {once: true});
      return true;
    };
    const poll = setInterval(() => { if (seen()) clearInterval(poll); }, 4);  // 4 ms resolution
  };
})();
"""
