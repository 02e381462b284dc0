"""Test helpers: a real local Prefect server with its UI (as docs/prefect.md starts it), and a look
at a flow run's page in headless Chromium through Playwright."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from flows.api_server import free_port

#: set (to anything) where the browser test must run rather than skip, as in .ci/run
REQUIRE_ENV = "UCFNET_REQUIRE_BROWSER"
#: where Prefect 3.9 serves its V2 UI, and a text only the V2 UI shows
V2_UI = "/v2"
V2_MARK = "Switch to V1 UI"
#: Debian's Chromium; UCFNET_CHROMIUM overrides
CHROMIUM = os.environ.get("UCFNET_CHROMIUM", "/usr/bin/chromium")
#: flags for a root user on a machine with no network beyond loopback
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def require_browser() -> None:
    """Skip unless Chromium and Playwright are here; fail instead where :data:`REQUIRE_ENV` is set."""
    missing = []
    if shutil.which(CHROMIUM) is None:
        missing.append(f"Chromium at {CHROMIUM} (apt-get install chromium)")
    if importlib.util.find_spec("playwright") is None:
        missing.append("playwright (pip install -e '.[dev]')")
    if missing:
        message = "browser test needs " + " and ".join(missing)
        if os.environ.get(REQUIRE_ENV):
            pytest.fail(message)
        pytest.skip(message)


@contextlib.contextmanager
def prefect_server(home: Path, timeout: float = 180.0) -> Iterator[str]:
    """``prefect server start`` on a free port with its own PREFECT_HOME; yields the UI's base URL.
    The server runs in its own process group, which is killed on exit."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_HOME=str(home), PREFECT_SERVER_ANALYTICS_ENABLED="false", PREFECT_UI_ENABLED="true",
               PREFECT_UI_API_URL=f"http://127.0.0.1:{port}/api")
    log = home / "server.log"
    home.mkdir(parents=True, exist_ok=True)
    with log.open("w") as out:
        server = subprocess.Popen(
            [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1", "--port", str(port)],
            env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout
        while True:
            if server.poll() is not None:
                raise AssertionError(f"prefect server start exited ({server.returncode}):\n{log.read_text()}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise AssertionError(f"the Prefect server did not answer within {timeout:.0f} s:\n{log.read_text()}")
            time.sleep(0.5)
        yield base
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()


# The report's images on the artifact's page: PNGs embedded as data URIs.
_REPORT_IMAGES = "[...document.images].filter(i => i.src.startsWith('data:image/png'))"


@dataclass
class PageLook:
    """What the flow run's page showed: its text on each tab, the report images that rendered, and
    the screenshots taken."""

    texts: dict[str, str] = field(default_factory=dict)
    rendered_images: int = 0
    screenshots: list[Path] = field(default_factory=list)


def _dismiss_popups(page: Any) -> None:
    """Close the UI's first-visit dialogs (the community sign-up, the V2 UI banner) if shown."""
    from playwright.sync_api import Error as PlaywrightError

    for label in ("Skip", "Dismiss"):
        button = page.get_by_role("button", name=label, exact=True)
        with contextlib.suppress(PlaywrightError):
            button.first.click(timeout=3_000)


def _launch(playwright: Any) -> Any:
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS)


def _new_page(browser: Any) -> Any:
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    # The community sign-up dialog can open seconds after the page (late on a loaded
    # machine) and then blocks every click: Playwright skips it whenever it shows.
    page.add_locator_handler(page.get_by_role("button", name="Skip", exact=True), lambda skip: skip.click())
    return page


def _open_run_page(page: Any, base: str, flow_run_id: str, run_name: str, timeout_ms: float) -> str:
    """Open the V2 UI's page of one flow run, wait for its name and the V2 mark, close the first-visit
    dialogs; returns the page's text."""
    page.goto(f"{base}{V2_UI}/runs/flow-run/{flow_run_id}", wait_until="domcontentloaded", timeout=timeout_ms)
    page.get_by_text(run_name).first.wait_for(timeout=timeout_ms)
    page.get_by_text(V2_MARK, exact=True).first.wait_for(timeout=timeout_ms)
    _dismiss_popups(page)
    return page.inner_text("body")


def look_at_run_page(base: str, flow_run_id: str, run_name: str, shot: Path,
                     timeout_ms: float = 90_000) -> tuple[dict[str, str], list[Path]]:
    """The V2 UI's page of one flow run in headless Chromium: its text as it opens and on its
    *Details* tab (where *Created By* is), with a screenshot of each (``shot``, ``shot``-details)."""
    from playwright.sync_api import sync_playwright

    shot.parent.mkdir(parents=True, exist_ok=True)
    details = shot.with_name(f"{shot.stem}-details{shot.suffix}")
    texts = {}
    with sync_playwright() as playwright:
        browser = _launch(playwright)
        try:
            page = _new_page(browser)
            texts["overview"] = _open_run_page(page, base, flow_run_id, run_name, timeout_ms)
            page.screenshot(path=str(shot))
            page.get_by_text("Details", exact=True).first.click(timeout=timeout_ms)
            page.get_by_text("Created By", exact=True).first.wait_for(timeout=timeout_ms)
            texts["details"] = page.inner_text("body")
            page.screenshot(path=str(details))
        finally:
            browser.close()
    return texts, [shot, details]


def look_at_flow_run(base: str, flow_run_id: str, run_name: str, task_name: str, artifact_keys: list[str],
                     images_key: str, out_dir: Path, timeout_ms: float = 90_000) -> PageLook:
    """Open the V2 UI's ``/v2/runs/flow-run/ID`` in headless Chromium (the UI a user gets: Prefect
    3.9 opens V2 by default and removes V1 in 3.10): wait for the run's name, then its Task Runs
    tab (for ``task_name``) and its Artifacts tab (for every key); then open the artifact
    ``images_key`` and count the images that rendered. A screenshot is taken of each view."""
    from playwright.sync_api import sync_playwright

    look = PageLook()
    out_dir.mkdir(parents=True, exist_ok=True)

    def snap(page: Any, name: str) -> None:
        shot = out_dir / f"{name}.png"
        page.screenshot(path=str(shot))
        look.screenshots.append(shot)

    with sync_playwright() as playwright:
        browser = _launch(playwright)
        try:
            page = _new_page(browser)
            look.texts["overview"] = _open_run_page(page, base, flow_run_id, run_name, timeout_ms)
            snap(page, "flow-run")
            page.get_by_text("Task Runs", exact=True).first.click(timeout=timeout_ms)
            page.get_by_text(task_name).first.wait_for(timeout=timeout_ms)
            look.texts["task runs"] = page.inner_text("body")
            snap(page, "flow-run-task-runs")
            page.get_by_text("Artifacts", exact=True).first.click(timeout=timeout_ms)
            for key in artifact_keys:
                page.get_by_text(key).first.wait_for(timeout=timeout_ms)
            look.texts["artifacts"] = page.inner_text("body")
            snap(page, "flow-run-artifacts")
            page.get_by_text(images_key).first.click(timeout=timeout_ms)
            page.locator("img[src^='data:image/png']").first.wait_for(timeout=timeout_ms)
            # An image in the DOM may not be decoded yet (on a loaded machine, seconds later):
            # wait until every one has loaded or failed, then count those that decoded.
            page.wait_for_function(f"() => {_REPORT_IMAGES}.every(i => i.complete)", timeout=timeout_ms)
            look.rendered_images = page.evaluate(
                f"async () => (await Promise.all({_REPORT_IMAGES}.map(i => i.decode().then(() => i.naturalWidth > 0,"
                " () => false)))).filter(Boolean).length"
            )
            look.texts["images"] = page.inner_text("body")
            snap(page, "artifact-report-images")
        finally:
            browser.close()
    return look
