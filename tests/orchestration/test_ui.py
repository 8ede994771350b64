"""The Dagster UI that ``howto3d ui`` serves, driven in a real headless Chromium: the stage asset
groups, an asset's partitions and metadata picture, one partition materialised from the UI, and a
SIGTERM that stops every process the command started."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import psutil
import pytest
from dagster import DagsterRunStatus

from howto3d.runner import store_instance
from pipeline.common.data_root import scan_data_root
from pipeline.settings import Settings
from tests.services import free_port

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER),
                                reason="needs Debian's chromium and chromium-driver (scripts/dev test installs them)")


def _start_ui(store: Path, port: int, log: Path) -> subprocess.Popen:
    cmd = [str(Path(sys.executable).parent / "howto3d"), "ui", "--store", str(store), "--port", str(port)]
    proc = subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env={**os.environ, "HF_HUB_OFFLINE": "1"})
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/server_info", timeout=2):
                return proc
        except OSError:
            assert proc.poll() is None, log.read_text()[-3000:]
            time.sleep(1)
    raise AssertionError(f"the UI did not start in 180 s:\n{log.read_text()[-3000:]}")


def _browser():  # noqa: ANN202 (selenium's WebDriver)
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1000"):
        options.add_argument(arg)
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    driver.implicitly_wait(20)
    return driver


def test_the_ui_shows_the_store_and_materialises_a_partition(tiny_run: Settings, tmp_path: Path) -> None:
    pytest.importorskip("selenium")
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    store = tmp_path / "store"  # a copy: the run launched below must not touch the shared finished store
    shutil.copytree(tiny_run.store_root, store)
    video = scan_data_root(tiny_run.data_root)[0]
    partition, port = f"{video.car_key}/{video.video_key}", free_port()
    ui = _start_ui(store, port, tmp_path / "ui.log")
    tree = [p.pid for p in psutil.Process(ui.pid).children(recursive=True)]
    driver = _browser()
    base = f"http://127.0.0.1:{port}"

    def text() -> str:
        return driver.find_element(By.TAG_NAME, "body").text

    def click(label: str) -> None:
        WebDriverWait(driver, 60).until(ec.element_to_be_clickable(
            (By.XPATH, f"//*[normalize-space(text())='{label}']"))).click()

    try:
        driver.get(f"{base}/asset-groups")
        groups = ("reconstruction", "alignment", "grounding")  # one asset group per paper stage
        WebDriverWait(driver, 90).until(lambda d: all(g in text() for g in groups))
        with contextlib.suppress(Exception):
            click("Skip")  # Dagster's community newsletter dialog on a new browser profile
        driver.get(f"{base}/assets/frames?view=partitions")
        WebDriverWait(driver, 60).until(lambda d: "Materialized (2)" in text())
        click(partition)
        WebDriverWait(driver, 60).until(lambda d: "Latest materialization" in text() and "preview" in text())
        click("[Show Markdown]")  # the middle frame, embedded in the materialisation's metadata
        image = WebDriverWait(driver, 30).until(ec.presence_of_element_located(
            (By.XPATH, "//img[starts-with(@src, 'data:image/png')]")))
        assert image.size["width"] > 50 and image.size["height"] > 30
        driver.get(f"{base}/assets/frames?view=partitions")
        click(partition)
        WebDriverWait(driver, 60).until(lambda d: "Latest materialization" in text())
        click("Materialize…")
        WebDriverWait(driver, 30).until(lambda d: "Launch 1 run" in text())
        click("Launch 1 run")
        instance = store_instance(store)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            launched = [r for r in instance.get_runs() if r.tags.get("dagster/partition") == partition
                        and "howto3d/pid" not in r.tags]  # launched by the UI, not by howto3d run
            if launched and launched[0].is_finished:
                break
            time.sleep(2)
        assert launched and launched[0].status == DagsterRunStatus.SUCCESS, launched
        driver.get(f"{base}/runs")
        WebDriverWait(driver, 60).until(lambda d: launched[0].run_id[:8] in text() and "Success" in text())
    finally:
        driver.quit()
        ui.send_signal(signal.SIGTERM)
        ui.wait(timeout=60)
    # every process `howto3d ui` started (dagster dev, webserver, daemon, code servers) has stopped
    deadline = time.monotonic() + 15  # children may take a moment after the parent to exit
    while True:
        survivors = [pid for pid in tree if _alive(pid)]
        if not survivors or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert len(tree) >= 3 and survivors == [], (tree, survivors)


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False
