"""Driving the annotate page in Chromium with selenium: open it, draw W3C pointer strokes."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.actions import interaction
from selenium.webdriver.common.actions.action_builder import ActionBuilder
from selenium.webdriver.common.actions.pointer_input import PointerInput
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage")
POINTERS = {"pen": interaction.POINTER_PEN, "mouse": interaction.POINTER_MOUSE,
            "touch": interaction.POINTER_TOUCH}


def find_chromium() -> tuple[str | None, str | None]:
    """(browser, chromedriver) executables, None where missing."""
    binary = next((found for name in CHROMIUM if (found := shutil.which(name))), None)
    return binary, shutil.which("chromedriver")


def start_chromium(binary: str, driver_path: str, profile: Path, size: tuple[int, int] = (1000, 760)):
    """A headless Chromium with a fresh profile, driven through Debian's chromedriver."""
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in (*FLAGS, f"--window-size={size[0]},{size[1]}", f"--user-data-dir={profile}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(driver_path), options=options)
    driver.set_page_load_timeout(30)
    return driver


def open_page(driver, url: str) -> None:
    driver.get(url)
    WebDriverWait(driver, 15).until(lambda d: d.execute_script("return document.body.dataset.ready") == "1")


def draw(driver, points: list[tuple[float, float]], kind: str = "pen", pressure: float = 0.5) -> None:
    """One stroke through ``points`` (image pixels) as pointer actions on canvas#sketch."""
    canvas = driver.find_element(By.ID, "sketch")
    w, h, iw, ih = driver.execute_script(
        "const c = arguments[0], r = c.getBoundingClientRect();"
        "return [r.width, r.height, c.width, c.height];", canvas)
    builder = ActionBuilder(driver, mouse=PointerInput(POINTERS[kind], kind), duration=20)

    def offset(x: float, y: float) -> tuple[int, int]:  # from the element's centre, CSS pixels
        return round((x + 0.5) / iw * w - w / 2), round((y + 0.5) / ih * h - h / 2)

    builder.pointer_action.move_to(canvas, *offset(*points[0]), pressure=pressure)
    builder.pointer_action.pointer_down(pressure=pressure)
    for x, y in points[1:]:
        builder.pointer_action.move_to(canvas, *offset(x, y), pressure=pressure)
    builder.pointer_action.pointer_up()
    builder.perform()


def line(x0: float, y0: float, x1: float, y1: float, n: int = 8) -> list[tuple[float, float]]:
    return [(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t) for t in np.linspace(0, 1, n)]
