"""Screenshots of the study's rater page and admin page (docs/screenshots/study-*.png), in headless chromium.

    PYTHONPATH=$PWD .venv/bin/python scripts/study_screenshots.py STUDY/ [OUT_DIR]

Serves STUDY/ with a throw-away responses folder, lets two raters answer a few clips through the page, and
captures the rater page (a clip just played, answer buttons live) and the admin page.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

from app.study.server import Background, Study


def driver(width: int = 1000, height: int = 860) -> webdriver.Chrome:
    """Headless chromium."""
    opts = Options()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--mute-audio", "--hide-scrollbars",
              "--autoplay-policy=no-user-gesture-required", f"--window-size={width},{height}"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)


def button(d: webdriver.Chrome, text: str):
    """The button with this visible text."""
    return d.find_element(By.XPATH, f"//button[normalize-space()='{text}']")


def answer_some(d: webdriver.Chrome, url: str, code: str, n: int, answers: str) -> None:
    """Start as `code`, skip the practice, answer n clips (answers: a string of r/f)."""
    d.get(url)
    d.find_element(By.ID, "rater").clear()
    d.find_element(By.ID, "rater").send_keys(code)
    d.find_element(By.ID, "agree").click()
    button(d, "Start").click()
    for i in range(n + 1):
        title = "Practice" if i == 0 else f"Clip {i} of"
        WebDriverWait(d, 20).until(lambda x, t=title: t in x.find_element(By.ID, "trial-title").text
                                   and button(x, "Play").is_enabled())
        button(d, "Play").click()
        WebDriverWait(d, 60).until(lambda x: button(x, "Real").is_enabled())
        button(d, "Fake" if i == 0 or answers[(i - 1) % len(answers)] == "f" else "Real").click()


def main(study_dir: str, out_dir: str = "docs/screenshots") -> None:
    out = Path(out_dir)
    with tempfile.TemporaryDirectory() as tmp:
        study = Study(study_dir, Path(tmp) / "responses")
        with Background(study) as url:
            d = driver()
            try:
                answer_some(d, url, "p02", 5, "rff")
                answer_some(d, url, "p03", 6, "ffr")
                d.get(url)
                d.find_element(By.ID, "rater").clear()
                d.find_element(By.ID, "rater").send_keys("p01")
                d.find_element(By.ID, "agree").click()
                button(d, "Start").click()
                WebDriverWait(d, 20).until(lambda x: button(x, "Play").is_displayed())
                button(d, "Play").click()                       # the practice clip
                WebDriverWait(d, 60).until(lambda x: button(x, "Real").is_enabled())
                button(d, "Real").click()
                WebDriverWait(d, 20).until(lambda x: "Clip 1" in x.find_element(By.ID, "trial-title").text)
                WebDriverWait(d, 20).until(lambda x: x.find_element(By.ID, "clip").get_property("readyState") >= 2)
                button(d, "Play").click()
                WebDriverWait(d, 60).until(lambda x: button(x, "Real").is_enabled())
                d.save_screenshot(str(out / "study-rater-1000x860.png"))
                d.get(f"{url}admin?token={study.token}")
                d.save_screenshot(str(out / "study-admin-1000x860.png"))
            finally:
                d.quit()


if __name__ == "__main__":
    main(*sys.argv[1:])
