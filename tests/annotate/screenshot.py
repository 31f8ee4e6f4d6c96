"""Make docs/annotate.png: the page in headless Chromium, a simulator goal frame under the canvas,
a sketch drawn over it with real pointer strokes (traced from the scene's ground-truth sketch).

    python tests/annotate/screenshot.py docs/annotate.png

Runs ``sketchify sim scenarios`` for one 256 px move_near goal, serves it, draws, screenshots.
"""

from __future__ import annotations

import io
import sys
import tempfile
import threading
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from page_actions import draw, find_chromium, open_page, start_chromium
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

from sketchify.annotate import AnnotateConfig, SketchStore, collect_images, make_server
from sketchify.cli import main

MAX_BYTES = 200_000


def traced_strokes(sketch_path: Path, min_length: float = 25.0) -> list[list[tuple[float, float]]]:
    """The ground-truth sketch's lines as polylines, the way a person would trace them."""
    gray = cv2.imread(str(sketch_path), cv2.IMREAD_GRAYSCALE)
    ink = (gray < 128).astype(np.uint8)
    contours, _ = cv2.findContours(ink, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    strokes = []
    for c in contours:
        if cv2.arcLength(c, False) < min_length:
            continue
        # a thin line's contour runs along it and back: traced whole, it draws the line once
        poly = cv2.approxPolyDP(c, 1.2, False)[:, 0, :]
        strokes.append([(float(x), float(y)) for x, y in poly])
    return strokes


def shrink_png(png: bytes) -> bytes:
    """A palette PNG (256 colours) small enough for docs/annotate.md."""
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    for colours in (256, 128, 64):
        buf = io.BytesIO()
        image.quantize(colours, dither=Image.Dither.NONE).save(buf, "PNG", optimize=True)
        if buf.tell() <= MAX_BYTES:
            return buf.getvalue()
        image = image.resize((image.width * 9 // 10, image.height * 9 // 10), Image.Resampling.LANCZOS)
    return buf.getvalue()


def main_(out_png: Path) -> None:
    binary, driver_path = find_chromium()
    if binary is None or driver_path is None:
        raise SystemExit("needs Debian's chromium and chromium-driver")
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = Path(tmp)
        assert main(["sim", "scenarios", "--skill", "move_near", "-n", "1", "--image-size", "256",
                     "--out", str(tmp_dir / "scenarios")]) == 0
        scenario = next((tmp_dir / "scenarios").iterdir())
        items, _ = collect_images([tmp_dir / "scenarios"])
        store = SketchStore(AnnotateConfig(out=tmp_dir / "out", annotator="alice"), items)
        server = make_server(store)
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        driver = start_chromium(binary, driver_path, tmp_dir / "profile", size=(1100, 720))
        try:
            open_page(driver, server.url)
            body = driver.find_element(By.TAG_NAME, "body")
            body.send_keys("1")  # black for the scene
            for stroke in traced_strokes(scenario / "sketch_clean.png"):
                draw(driver, stroke, "pen", pressure=0.55)
            body.send_keys("2")  # red for the objects that moved
            driver.execute_script("document.getElementById('width').value = 4;")
            cx, cy = 126, 158
            ring = [(cx + 22 * np.cos(t), cy + 16 * np.sin(t)) for t in np.linspace(0, 2 * np.pi, 24)]
            draw(driver, ring, "pen", pressure=0.6)
            driver.execute_script("document.getElementById('opacity').value = 45;"
                                  "document.getElementById('opacity').dispatchEvent(new Event('input'));")
            driver.find_element(By.ID, "save").click()
            status = driver.find_element(By.ID, "status")
            WebDriverWait(driver, 10).until(lambda d: status.text.startswith("saved "))
            png = driver.get_screenshot_as_png()
        finally:
            driver.quit()
            server.shutdown()
            server.server_close()
    out_png.write_bytes(shrink_png(png))
    print(f"{out_png}: {out_png.stat().st_size} bytes")


if __name__ == "__main__":
    main_(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/annotate.png"))
