"""Screenshots of the labeling page for docs/: a maze task and a MuJoCo task.

    .venv/bin/python scripts/labeling_screenshots.py [OUT_DIR]   (default: docs/)

Needs Debian's chromium and chromium-driver and the `selenium` test extra. Each page shows
one pair of a small generated dataset, served by a real HumanLabelerService on a free port.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.support.ui import WebDriverWait

from opal_pipeline.data.schema import write_parquet
from opal_pipeline.labeling.service import HumanLabelerService
from opal_pipeline.preference.labelers import Query

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1120,760",
         "--hide-scrollbars")


def _browser(profile: str) -> webdriver.Chrome:
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)


def _shoot(driver, work: Path, dataset: Path, task: str, query: Query, instruction: str, out: Path,
           settle_s: float) -> None:
    service = HumanLabelerService(work / task, port=0, instruction=instruction, undo_seconds=0.0,
                                  announce=lambda message: None)
    context = {"stage": "ensemble-infogain/seed0", "total": 15, "task": task}

    def ask() -> None:
        try:
            service.label(str(dataset), [query], context)
        except RuntimeError:  # closed after the screenshot, unanswered
            pass

    thread = threading.Thread(target=ask, daemon=True)
    thread.start()
    try:
        while not service.url:
            time.sleep(0.05)
        driver.get(service.url)
        WebDriverWait(driver, 60).until(lambda d: d.execute_script("return document.body.dataset.state") == "query")
        WebDriverWait(driver, 120).until(lambda d: d.execute_script(  # clips rendered and loaded
            "return document.querySelectorAll('.view[data-ready]').length === 2"))
        time.sleep(settle_s)
        png = work / f"{task}.png"
        driver.save_screenshot(str(png))
        image = Image.open(png).convert("RGB")
        image.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
        print(f"{out}: {out.stat().st_size // 1024} KiB")
    finally:
        service.close()


def main() -> None:
    out_dir = Path(sys.argv[1] if len(sys.argv) > 1 else "docs")
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="opal-shots-"))
    from opal_pipeline.data.maze2d import generate_maze2d
    from opal_pipeline.data.mujoco_random import generate_locomotion_random

    maze = work / "medium.parquet"
    write_parquet(generate_maze2d("medium", 3000, seed=1), maze)
    cheetah = work / "halfcheetah.parquet"
    write_parquet(generate_locomotion_random("halfcheetah", 1200, seed=0), cheetah)
    driver = _browser(str(work / "profile"))
    try:
        _shoot(driver, work, maze, "maze2d-medium", Query(17, 1200, 2350, 50, 3),
               "Prefer the path that heads toward the goal (the green circle).", out_dir / "labeling-maze.png", 1.2)
        _shoot(driver, work, cheetah, "halfcheetah-random", Query(4, 130, 700, 50, 3),
               "Prefer the cheetah that moves forward (to the right) faster.", out_dir / "labeling-mujoco.png", 1.3)
    finally:
        driver.quit()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
