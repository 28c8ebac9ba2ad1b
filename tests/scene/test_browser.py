"""The scene in a real browser: headless Chromium (Debian's chromium + chromium-driver, driven by selenium) loads
the page served by viser; the 3D canvas is drawn (not blank), a joint change alters the scene and the DRR panel,
Plan shows the ghost, a second tab sees the same state and closing it leaves the server running, and the physics
X-ray button shows an exposure. Timings (page ready, a joint key to the first frame drawn with the new pose and to
the coarse DRR shown, timed inside the page by tests/scene/scene_probe.py) are printed, not asserted (run with -s)."""

from __future__ import annotations

import io
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from scene_probe import PROBE_JS  # tests/scene/scene_probe.py: the in-page timings (also scripts/scene_latency.py)

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
GUI_PANEL_PX = 380  # the viser control panel on the right; the 3D view is the rest
TOAST_PX = 170  # viser's "software WebGL" notice at the top left

pytestmark = pytest.mark.skipif(not (CHROMIUM.exists() and CHROMEDRIVER.exists()),
                                reason="Debian chromium and chromium-driver are not installed (.ci/run installs them)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout_s: float = 30.0, step_s: float = 0.05):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        v = cond()
        if v:
            return time.perf_counter() - t0
        time.sleep(step_s)
    raise AssertionError(f"condition not met within {timeout_s} s")


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="carmnav-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
              "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
              "--window-size=1100,720", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"):
        opts.add_argument(a)
    driver = webdriver.Chrome(options=opts, service=Service(str(CHROMEDRIVER)))
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def server(demo_model):
    from carmnav.scene import serve

    # CARMNAV_SCENE_ENV_MAP=warehouse measures the page with viser's image-based lighting (docs/scene.md)
    srv = serve(demo_model, port=_free_port(), settle_s=0.3,
                environment_map=os.environ.get("CARMNAV_SCENE_ENV_MAP") or None)
    try:
        yield srv
    finally:
        srv.stop()


def _view(driver) -> np.ndarray:
    """The 3D view's pixels (RGB float), without the GUI panel and the notice."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB")).astype(float)
    return img[TOAST_PX:, : img.shape[1] - GUI_PANEL_PX]


def _drawn(img: np.ndarray) -> float:
    """Fraction of pixels that differ from the page's white background by more than 30 levels."""
    return float(np.mean(np.abs(img - 255.0).max(axis=2) > 30))


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a - b).max(axis=2) > 40))


def _sliders(driver):
    return driver.find_elements("css selector", "[role=slider]")


def _drr_src(driver) -> str:
    """The DRR panel's image address (viser sends GUI images as blobs; its logos are inline SVG)."""
    imgs = [e.get_attribute("src") for e in driver.find_elements("css selector", "img")]
    return next((s for s in imgs if s and s.startswith("blob:")), "")


_PIXELS_JS = """
const img = Array.from(document.querySelectorAll('img')).find(e => e.src.startsWith('blob:'));
if (!img || !img.complete || !img.naturalWidth) return null;
const c = document.createElement('canvas'); c.width = 32; c.height = 32;
const g = c.getContext('2d'); g.drawImage(img, 0, 0, 32, 32);
return Array.from(g.getImageData(0, 0, 32, 32).data);
"""


def _drr_pixels(driver) -> np.ndarray | None:
    """The DRR panel as the page shows it: (32, 32) grey levels read back from the <img>."""
    data = driver.execute_script(_PIXELS_JS)
    return None if data is None else np.asarray(data, float).reshape(32, 32, 4)[..., 0]


_FPS_JS = """
const done = arguments[arguments.length - 1];
let n = 0; const t0 = performance.now();
function f() {
  n++;
  if (performance.now() - t0 < 1000) requestAnimationFrame(f); else done(n / ((performance.now() - t0) / 1000));
}
requestAnimationFrame(f);
"""


def test_scene_joint_drr_and_plan_in_headless_chromium(browser, server):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    browser.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": PROBE_JS})
    t0 = time.perf_counter()
    browser.get(server.url)
    _wait(lambda: len(_sliders(browser)) >= 8, step_s=0.02)
    gui_s = time.perf_counter() - t0
    _wait(lambda: _drr_src(browser))
    _wait(lambda: _drawn(_view(browser)) > 0.02, timeout_s=60)
    ready_s = time.perf_counter() - t0
    page = browser.execute_script("return window.__carmnavTimes")
    assert {"controls", "drawn"} <= set(page), page  # the page saw itself drawn (its own read-back of the view)
    time.sleep(0.5)  # let the renderer settle
    before = _view(browser)
    stats = (before.mean(), before.std(), _drawn(before))
    assert stats[1] > 10 and stats[2] > 0.02, stats  # 3D content, not a blank canvas
    fps = browser.execute_async_script(_FPS_JS)  # the page's frame rate: the in-page timings' resolution

    # a joint control: the orbital slider, moved with the keyboard as a user would (End: to its upper limit)
    orbital = _sliders(browser)[7]
    assert float(orbital.get_attribute("aria-valuemin")) == pytest.approx(-45.0)
    assert float(orbital.get_attribute("aria-valuemax")) == pytest.approx(90.0)
    src0, n_pose, n_coarse = _drr_src(browser), server.pose_updates, server.preview_updates["coarse"]
    drr0 = _drr_pixels(browser)
    assert drr0 is not None and drr0.std() > 10  # the DRR panel shows an image, not a flat field
    q0 = server.model.q.copy()
    browser.execute_script("window.__carmnavArm()")
    _wait(lambda: browser.execute_script("return window.__carmnavMove.ready"), timeout_s=10)  # the view sampled
    orbital.send_keys(Keys.END)
    _wait(lambda: server.pose_updates > n_pose, step_s=0.002)
    _wait(lambda: server.preview_updates["coarse"] > n_coarse, step_s=0.002)
    server_pose_ms, server_coarse_ms = 1000 * server.last_pose_s, 1000 * server.preview_s["coarse"]  # this move's
    _wait(lambda: _drr_src(browser) != src0, step_s=0.01)
    move = {}
    _wait(lambda: {"scene_ms", "drr_ms"} <= set(move.update(browser.execute_script(
        "return Object.assign({}, window.__carmnavMove, {base: null})")) or move), timeout_s=30)
    _wait(lambda: abs(server.model.q[7] - server.model.device.upper[7]) < 1e-9)
    _wait(lambda: server.preview_updates["full"] >= 2)  # the full-resolution preview once the slider settles
    _wait(lambda: _changed(before, _view(browser)) > 0.002, timeout_s=20)  # the C rotated on screen
    _wait(lambda: np.mean(np.abs(_drr_pixels(browser) - drr0) > 20) > 0.02, timeout_s=20)  # the DRR: another view
    assert np.allclose(np.delete(server.model.q, 7), np.delete(q0, 7))  # only the orbital joint moved

    # the physical X-ray on request: the panel shows carmnav.xray's exposure
    src1 = _drr_src(browser)
    xbutton = browser.find_element(By.XPATH, "//button[contains(normalize-space(), 'X-ray')]")
    browser.execute_script("arguments[0].scrollIntoView();", xbutton)
    xbutton.click()
    _wait(lambda: server.xray_updates == 1, timeout_s=60)
    _wait(lambda: _drr_src(browser) != src1 and "kVp" in browser.find_element(By.TAG_NAME, "body").text)

    # a second tab sees the same state; closing it leaves the server (and the first tab) running
    first = browser.current_window_handle
    browser.switch_to.new_window("tab")
    browser.get(server.url)
    _wait(lambda: len(_sliders(browser)) >= 8)
    _wait(lambda: abs(float(_sliders(browser)[7].get_attribute("aria-valuenow")) - np.degrees(server.model.q[7]))
          < 1e-6)
    browser.close()
    browser.switch_to.window(first)

    # Plan: the ghost C-arm appears
    assert server.model.ghost_q is None
    pre_plan = _view(browser)
    button = browser.find_element(By.XPATH, "//button[normalize-space()='Plan']")
    browser.execute_script("arguments[0].scrollIntoView();", button)
    t_plan = time.perf_counter()
    button.click()
    _wait(lambda: server.model.ghost_q is not None, timeout_s=60)
    plan_s = time.perf_counter() - t_plan
    _wait(lambda: _changed(pre_plan, _view(browser)) > 0.002, timeout_s=20)
    ghost_src = server.model.frames()["ghost/source"]
    assert np.allclose(ghost_src[:3, 3], server.model.plan.tracker_from_source[:3, 3], atol=1e-4)
    assert "Remaining moves" in browser.find_element(By.TAG_NAME, "body").text
    print(f"\nbrowser: page ready {ready_s:.2f} s by WebDriver polling (controls shown after {gui_s:.2f} s); in the "
          f"page: controls {page['controls'] / 1000:.2f} s, 3D view drawn {page['drawn'] / 1000:.2f} s after "
          f"navigation start; {fps:.0f} frames/s. Orbital End key (0 -> 90 deg), timed in the page, ms after the "
          f"keydown: the first frame drawn with the new pose {move['scene_ms']:.0f} (message to the server "
          f"{move['post_ms']:.1f}, its answer back {move['msg_ms']:.1f}, that frame started {move['render_ms']:.1f}, "
          f"its JavaScript {move['render_js_ms']:.1f} ms, drawn and read back {move['readback_ms'][-1]:.1f} ms later, "
          f"{move['frames_to_scene']} frame(s) drawn from the answer to it); DRR panel's image replaced "
          f"{move['drr_src_ms']:.0f} ({move['level']}) and loaded {move['drr_ms']:.0f}; server side: pose "
          f"update {server_pose_ms:.1f} ms, coarse DRR {server_coarse_ms:.1f} ms; load average "
          f"{os.getloadavg()[0]:.1f}; physics X-ray "
          f"{server.xray_s:.2f} s; Plan to ghost {plan_s:.2f} s; 3D view mean {stats[0]:.0f} std {stats[1]:.0f} "
          f"drawn {100 * stats[2]:.0f} %")
