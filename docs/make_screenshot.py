"""Screenshot the viser viewer in headless Chromium.

``python docs/make_screenshot.py [OUT.png]`` starts the stand-alone demo
(``rehab demo``, hip sine on the ``patient`` scenario), applies a 40 N m hip
torque pulse to all three controllers at t = 7 s and takes the picture at
t ~ 14 s (hip near peak flexion). ``python docs/make_screenshot.py OUT.png URL`` photographs a running viewer.
Needs Playwright and a Chromium (``/usr/bin/chromium`` by default, ``CHROMIUM`` overrides).
"""

from __future__ import annotations

import os
import sys
import time

DISMISS_JS = """() => {
  for (const el of document.querySelectorAll('div, p, span')) {
    if (el.textContent !== 'Software WebGL rendering detected') continue;
    let n = el;
    for (let i = 0; i < 8 && n; i++, n = n.parentElement) {
      const b = n.querySelector && n.querySelector('button');
      if (b) { b.click(); return true; }
    }
  }
  return false;
}"""


def shoot(url: str, out: str, wait_s: float = 8.0, size: tuple[int, int] = (1600, 1000), actions=None) -> None:
    """Open ``url``, wait, dismiss the software-rendering notice, run ``actions(page)``, save ``out``."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=os.environ.get("CHROMIUM", "/usr/bin/chromium"),
            args=[
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--disable-background-networking",
                "--use-gl=swiftshader",
                "--enable-unsafe-swiftshader",
            ],
        )
        page = browser.new_page(viewport={"width": size[0], "height": size[1]})
        page.goto(url)
        time.sleep(wait_s)
        page.evaluate(DISMISS_JS)
        if actions:
            actions(page)
        time.sleep(0.5)
        page.screenshot(path=out)
        browser.close()


def main() -> int:
    out = sys.argv[1] if len(sys.argv) > 1 else "docs/demo.png"
    if len(sys.argv) > 2:
        shoot(sys.argv[2], out)
        print(out)
        return 0
    from app.viewer import start_demo

    handle = start_demo(port=0, exercise="sine", scenario="patient")
    engine = handle.viewer.engine

    def pulse(page) -> None:
        while engine.t < 7.0:
            time.sleep(0.05)
        engine.disturb(0, 40.0, 0.3)
        while engine.t < 12.6:  # the picture lands ~1.5 s later: hip flexion near its peak at 4.5 pi
            time.sleep(0.05)

    try:
        shoot(handle.url, out, 4.0, actions=pulse)
    finally:
        handle.stop()
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
