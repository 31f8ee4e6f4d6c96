"""The page in a real headless Chromium: pointer strokes drawn on the canvas end up in the saved
PNG where they were drawn; undo/redo, reload-keeps-draft, the opacity slider, free-hand mode."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from annotate_fixtures import api_json, serving, write_scene
from page_actions import draw, line, open_page
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import WebDriverWait

W, H = 96, 64  # the images' size; the page shows them ~9x larger


@pytest.fixture
def scenes(tmp_path: Path) -> list[Path]:
    return [write_scene(tmp_path / "in" / f"frame-{i}.png", W, H, seed=i) for i in range(2)]


def saved(driver, path: str) -> bool:
    """Wait until the page says it saved ``path``."""
    el = driver.find_element(By.ID, "status")
    # Generous: with two test workers and Chromium on two cores a save can take seconds.
    WebDriverWait(driver, 30).until(lambda d: el.text.startswith(("saved ", "not saved")))
    assert el.text == f"saved {path}"
    return True


def alpha_at(driver, x: int, y: int) -> int:
    """The canvas's alpha at image pixel (x, y): > 0 where a stroke is drawn."""
    return driver.execute_script(
        "return document.getElementById('sketch').getContext('2d')"
        ".getImageData(arguments[0], arguments[1], 1, 1).data[3];", x, y)


def test_a_pen_stroke_is_saved_where_it_was_drawn(browser, tmp_path, scenes):
    out = tmp_path / "out"
    with serving(out, scenes, annotator="tester") as server:
        open_page(browser, server.url)
        # the image is under the canvas, the same size: the canvas is what the pointer hits
        photo, canvas = (browser.find_element(By.ID, i) for i in ("photo", "sketch"))
        assert photo.rect == canvas.rect and canvas.rect["width"] > 4 * W
        assert browser.execute_script(
            "const r = arguments[0].getBoundingClientRect();"
            "return document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2).id;", canvas) == "sketch"
        assert browser.find_element(By.ID, "progress").text == "0 of 2 done"
        browser.find_element(By.TAG_NAME, "body").send_keys("2")  # colour 2: red
        draw(browser, line(10, 40, 80, 12), "pen")
        browser.find_element(By.ID, "save").click()
        assert saved(browser, "sketches/frame-0_00.png")
        assert browser.find_element(By.ID, "progress").text == "1 of 2 done"

        # saving again asks before replacing; Cancel writes nothing, "save new" adds a repeat
        browser.find_element(By.ID, "save").click()
        WebDriverWait(browser, 5).until(lambda d: d.switch_to.alert)
        assert "Replace sketches/frame-0_00.png" in browser.switch_to.alert.text
        browser.switch_to.alert.dismiss()
        assert not (out / "sketches" / "frame-0_01.png").exists()
        browser.find_element(By.ID, "save-new").click()
        assert saved(browser, "sketches/frame-0_01.png")

    sketch = cv2.cvtColor(cv2.imread(str(out / "sketches" / "frame-0_00.png")), cv2.COLOR_BGR2RGB)
    assert sketch.shape == (H, W, 3)
    for x, y in line(12, 39.4, 78, 12.8, 30):  # along the stroke (inside its ends): red
        r, g, b = (int(v) for v in sketch[round(y), round(x)])
        assert r > 170 and g < 90 and b < 110, (x, y, (r, g, b))
    drawn = (sketch.min(axis=2) < 200).nonzero()
    assert len(drawn[0]) > 60
    # and nowhere else: every drawn pixel is within the stroke's half width (+1) of the line
    d = np.abs((12 - 40) * (drawn[1] - 10) - (80 - 10) * (drawn[0] - 40)) / np.hypot(28, 70)
    assert d.max() <= 3.5
    assert (sketch[H - 5 :, :] == 255).all()  # white background, not the photo
    row = json.loads((out / "annotations.jsonl").read_text().splitlines()[0])
    assert (row["annotator"], row["mode"], row["strokes"]) == ("tester", "line", 1)
    assert np.array_equal(cv2.imread(str(out / "images" / "frame-0.png")), cv2.imread(str(scenes[0])))


def test_undo_redo_and_a_reload_keeps_the_draft(browser, tmp_path, scenes):
    with serving(tmp_path / "out", scenes) as server:
        open_page(browser, server.url)
        browser.find_element(By.ID, "next").click()  # the second image, to check the reload returns to it
        WebDriverWait(browser, 5).until(lambda d: d.find_element(By.ID, "item-name").text == "frame-1")
        draw(browser, line(10, 15, 85, 15), "mouse")
        draw(browser, line(10, 50, 85, 50), "mouse")
        assert alpha_at(browser, 50, 15) > 0 and alpha_at(browser, 50, 50) > 0
        browser.find_element(By.TAG_NAME, "body").send_keys(Keys.CONTROL, "z")
        assert alpha_at(browser, 50, 15) > 0 and alpha_at(browser, 50, 50) == 0
        browser.find_element(By.ID, "redo").click()
        assert alpha_at(browser, 50, 50) > 0
        browser.find_element(By.ID, "undo").click()
        assert alpha_at(browser, 50, 50) == 0
        WebDriverWait(browser, 10).until(
            lambda d: len(api_json(server, "GET", "/api/draft/frame-1")[1]["strokes"]) == 1)

        browser.refresh()
        open_page(browser, browser.current_url)
        assert browser.find_element(By.ID, "item-name").text == "frame-1"
        WebDriverWait(browser, 5).until(lambda d: alpha_at(d, 50, 15) > 0)
        assert alpha_at(browser, 50, 50) == 0
        stroke = api_json(server, "GET", "/api/draft/frame-1")[1]["strokes"][0]
        assert stroke["tool"] == "pen" and stroke["pressure"] is False  # a mouse: no pressure
        assert stroke["points"][0][:2] == pytest.approx([10, 15], abs=0.6)  # image pixels
        assert stroke["points"][-1][:2] == pytest.approx([85, 15], abs=0.6)


def test_the_opacity_slider_fades_the_image(browser, tmp_path, scenes):
    with serving(tmp_path / "out", scenes) as server:
        open_page(browser, server.url)
        slider, photo = browser.find_element(By.ID, "opacity"), browser.find_element(By.ID, "photo")
        opacity = lambda: float(photo.value_of_css_property("opacity"))  # noqa: E731
        assert opacity() == pytest.approx(0.6)
        slider.send_keys(Keys.HOME)
        assert opacity() == 0.0
        slider.send_keys(Keys.END)
        assert opacity() == 1.0
        for _ in range(10):
            slider.send_keys(Keys.ARROW_LEFT)
        assert opacity() == pytest.approx(0.9)
        browser.find_element(By.TAG_NAME, "body").send_keys("o")  # O hides the image...
        assert opacity() == 0.0
        browser.find_element(By.TAG_NAME, "body").send_keys("o")  # ...and shows it again
        assert opacity() == pytest.approx(0.9)


def test_freehand_mode_shows_the_image_beside_a_blank_canvas(browser, tmp_path, scenes):
    out = tmp_path / "out"
    browser.set_window_size(640, 480)  # a small window: strokes still land in image pixels
    try:
        with serving(out, scenes, mode="freehand") as server:
            open_page(browser, server.url)
            photo, board = browser.find_element(By.ID, "photo"), browser.find_element(By.ID, "board")
            assert photo.find_element(By.XPATH, "..").get_attribute("id") == "reference"
            a, b = board.rect, photo.rect
            assert b["x"] >= a["x"] + a["width"] or a["x"] >= b["x"] + b["width"]  # side by side
            assert board.value_of_css_property("background-color") in ("rgba(255, 255, 255, 1)", "rgb(255, 255, 255)")
            draw(browser, line(20, 20, 70, 45), "touch")  # a finger
            browser.find_element(By.TAG_NAME, "body").send_keys("s")
            assert saved(browser, "sketches/frame-0_00.png")
    finally:
        browser.set_window_size(1000, 760)
    sketch = cv2.imread(str(out / "sketches" / "frame-0_00.png"), cv2.IMREAD_GRAYSCALE)
    for x, y in line(22, 21, 68, 44, 20):
        assert sketch[round(y), round(x)] < 80, (x, y)
    assert (sketch[:10, :] == 255).all() and (sketch[:, 85:] == 255).all()
    assert json.loads((out / "annotations.jsonl").read_text())["mode"] == "freehand"


def test_pen_pressure_sets_the_width(browser, tmp_path, scenes):
    with serving(tmp_path / "out", scenes) as server:
        open_page(browser, server.url)
        draw(browser, line(10, 16, 85, 16), "pen", pressure=0.1)
        draw(browser, line(10, 46, 85, 46), "pen", pressure=1.0)
        column = browser.execute_script(
            "const c = document.getElementById('sketch').getContext('2d');"
            "return Array.from(c.getImageData(48, 0, 1, 64).data).filter((v, i) => i % 4 == 3);")
        light, firm = sum(a > 128 for a in column[:32]), sum(a > 128 for a in column[32:])
        assert 0 < light < firm and firm >= 4, (light, firm)  # width 3 px x (0.2 + 1.6 p)
