"""Screenshot the viser viewer in headless Chromium: ``python docs/make_screenshot.py [URL] [OUT.png] [WAIT_S]``.

Starts the stand-alone demo (``rehab demo``) on a free port unless a URL is given.
Needs Playwright and a Chromium (``/usr/bin/chromium`` by default, ``CHROMIUM`` overrides).
"""

from __future__ import annotations

import os
import sys
import time


def shoot(url: str, out: str, wait_s: float = 8.0, size: tuple[int, int] = (1600, 900), actions=None) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=os.environ.get("CHROMIUM", "/usr/bin/chromium"),
                                    args=["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                          "--disable-background-networking", "--use-gl=swiftshader",
                                          "--enable-unsafe-swiftshader"])
        page = browser.new_page(viewport={"width": size[0], "height": size[1]})
        page.goto(url)
        time.sleep(wait_s)
        if actions:
            actions(page)
        page.screenshot(path=out)
        browser.close()


def main() -> int:
    url = sys.argv[1] if len(sys.argv) > 1 and sys.argv[1] != "-" else None
    out = sys.argv[2] if len(sys.argv) > 2 else "docs/demo.png"
    wait_s = float(sys.argv[3]) if len(sys.argv) > 3 else 8.0
    handle = None
    if url is None:
        from app.viewer import start_demo

        handle = start_demo(port=8095)
        url = handle.url
    try:
        shoot(url, out, wait_s)
    finally:
        if handle is not None:
            handle.stop()
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
