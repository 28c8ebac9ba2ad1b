"""Regenerate the scene pictures of README.md and docs/scene.md (docs/img/ by default).

    python scripts/scene_screenshots.py [OUT_DIR]

Writes ``scene_default.png`` (the demo scene at the home pose in the browser), ``scene_planned.png`` (after Plan:
the ghost C-arm and the moves) and ``scene_snapshot.png`` (the renderer-independent matplotlib picture of the
planned scene, as in the demo report). The browser pictures come from headless Chromium (Debian's ``chromium`` and
``chromium-driver``) driven by selenium, as in tests/scene/test_browser.py. Prints the timings it measured.
"""

from __future__ import annotations

import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(cond, timeout_s: float = 60.0) -> float:
    t0 = time.perf_counter()
    while not cond():
        if time.perf_counter() - t0 > timeout_s:
            raise SystemExit(f"timed out after {timeout_s} s")
        time.sleep(0.1)
    return time.perf_counter() - t0


def main(out_dir: Path) -> None:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    from carmnav.demo._stage_scene import demo_scene
    from carmnav.io import atomic_write, ensure_folder
    from carmnav.scene import serve, snapshot_figure

    ensure_folder(out_dir, "picture folder")
    model = demo_scene()
    server = serve(model, port=_free_port())
    profile = tempfile.mkdtemp(prefix="carmnav-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
              "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
              "--window-size=1280,800", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"):
        opts.add_argument(a)
    driver = webdriver.Chrome(options=opts, service=Service("/usr/bin/chromedriver"))
    try:
        t0 = time.perf_counter()
        driver.get(server.url)
        _until(lambda: any((e.get_attribute("src") or "").startswith("blob:")
                           for e in driver.find_elements("css selector", "img")))
        print(f"page ready in {time.perf_counter() - t0:.1f} s")
        # close viser's "software WebGL" notice (headless Chromium renders WebGL on the CPU)
        for b in driver.find_elements("css selector", "button.mantine-Notification-closeButton, "
                                                       "[class*=Notification] button"):
            b.click()
        time.sleep(2.0)
        png = driver.get_screenshot_as_png()
        atomic_write(out_dir / "scene_default.png", lambda p: p.write_bytes(png), suffix=".png")
        t0 = time.perf_counter()
        server.plan()
        print(f"plan in {time.perf_counter() - t0:.2f} s")
        time.sleep(3.0)
        png = driver.get_screenshot_as_png()
        atomic_write(out_dir / "scene_planned.png", lambda p: p.write_bytes(png), suffix=".png")
    finally:
        driver.quit()
        server.stop()
        shutil.rmtree(profile, ignore_errors=True)
    data = snapshot_figure(model, title="carmnav.scene: the planned ghost (blue) and the live C-arm")
    atomic_write(out_dir / "scene_snapshot.png", lambda p: p.write_bytes(data), suffix=".png")
    for name in ("scene_default.png", "scene_planned.png", "scene_snapshot.png"):
        print(out_dir / name)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "img")
