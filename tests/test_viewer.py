"""gnnnav view: a self-contained HTML page of one episode; failure kinds; the richer render."""

import re
import shutil

import numpy as np
import pytest

from stages.artefacts import Episode, read_rollouts, write_maps, write_rollouts
from tests.conftest import box_ring, room


def head_on(policy="gnn", trace=True, side=12.0) -> Episode:
    """Robot 0 crosses a 300 x 300 room to its target, robot 1 goes for the same one and ends beside it."""
    T = 40
    s = np.linspace(0, 1, T + 1)[:, None]
    a = np.hstack([50 + 200 * s, 150 + side * np.sin(np.pi * s)])
    b = np.hstack([150 + 65 * s, 60 + side * np.sin(np.pi * s) + 90 * s])
    pos = np.stack([a, b], axis=1)
    targets = np.array([[250.0, 150.0], [50.0, 150.0]])
    u = np.diff(pos, axis=0)
    t = {}
    if trace:
        t = {"nodes": np.array([[150.0, 60.0], [150.0, 240.0]], np.float32), "node_edges": np.array([[0, 1]], np.int32),
             "target_router": np.array([[True, False], [False, True]]),
             "robot_router": np.array([[[True, True], [False, True]], [[True, False], [True, True]]]),
             "robot_target": np.array([[[False, False], [False, False]], [[True, False], [False, False]]]),
             "waypoints": np.array([[[150, 60], [150, 240]], [[250, 150], [50, 150]]], np.float32), "comm_interval": 20}
    return Episode("n002-000000", "000000", "disk", 10.0, 1.0, T, 10.0, policy, targets, pos, u, u,
                   np.tile([0, 1], (T, 1)), np.zeros((T, 2), np.int64), failure="timeout", trace=t)


@pytest.fixture
def files(tmp_path):
    write_maps(tmp_path / "m.h5", [room([box_ring(130, 120, 170, 180)])], "x")
    write_rollouts(tmp_path / "g.h5", [head_on()], "c", {}, {"robots": "[2]"})
    write_rollouts(tmp_path / "e.h5", [head_on("expert", trace=False, side=20.0)], "c", {}, {"robots": "[2]"})
    return tmp_path


def test_the_page_embeds_exactly_the_rollout_and_asks_for_nothing_outside(files, invoke):
    from stages.evaluate.viewer import embedded_data

    d = files
    r = invoke("view", d / "g.h5", "--maps", d / "m.h5", "--compare", d / "e.h5", "--out", d / "v.html")
    assert r.exit_code == 0, r.output
    page = (d / "v.html").read_text()
    data = embedded_data(page)
    (g,), _ = read_rollouts(d / "g.h5")
    (e,), _ = read_rollouts(d / "e.h5")
    for run, ep in zip(data["runs"], (g, e)):
        assert np.array_equal(np.array(run["positions"]), ep.positions) and np.array_equal(np.array(run["targets"]), ep.targets)
    assert data["runs"][0]["comm"]["robot_router"] == [[[0, 0], [0, 1], [1, 1]], [[0, 0], [1, 0], [1, 1]]]
    assert data["runs"][0]["kind"] == "two on one target" and data["runs"][1]["policy"] == "expert"
    # nothing to fetch: no URL, no element that loads a resource, no request API
    assert not re.search(r"https?:|//[a-z]|<link|<img|<iframe|\bsrc=|@import|url\(|fetch\(|XMLHttpRequest|WebSocket", page)
    r = invoke("view", d / "g.h5", "--maps", d / "m.h5", "--episode", "n009-000000", "--out", d / "x.html")
    assert r.exit_code == 2 and "no episode n009-000000" in r.output and not (d / "x.html").exists()
    other = head_on("expert", trace=False)
    other.targets = other.targets[::-1].copy()
    write_rollouts(d / "o.h5", [other], "c", {}, {"robots": "[2]"})
    r = invoke("view", d / "g.h5", "--maps", d / "m.h5", "--compare", d / "o.h5", "--out", d / "x.html")
    assert r.exit_code == 2 and "with the same targets" in r.output and not (d / "x.html").exists()


def test_failure_kinds_say_where_the_unreached_robots_stood():
    from stages.evaluate.failures import count_kinds, failure_kind

    ep = head_on()  # robot 1 ends 35 from robot 0's held target, 165 from its free one
    assert failure_kind(ep) == "two on one target"
    lost = head_on()
    lost.positions = lost.positions.copy()
    lost.positions[-1, 1] = [150.0, 280.0]  # far from every target
    assert failure_kind(lost) == "lost, far from a free target"
    near = head_on()
    near.positions = near.positions.copy()
    near.positions[-1, 1] = [90.0, 150.0]  # 40 from its free target, 160 from the held one
    assert failure_kind(near) == "timeout near a free target"
    won = head_on()
    won.failure = ""
    crash = head_on()
    crash.failure = "collision"
    counts = count_kinds([ep, lost, near, won, crash])
    assert counts == {"collision": 1, "deadlock": 0, "two on one target": 1, "lost, far from a free target": 1,
                      "timeout near a free target": 1}


def _browser():
    """A headless Debian Chromium driven by Selenium, or the reason there is none."""
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not chromium or not driver:
        return None, ("Debian's chromium and chromium-driver are not installed (.ci/run installs them: "
                      "apt-get install chromium chromium-driver)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return None, "selenium is not installed (make install puts it in .venv with the dev extra)"
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1500,900", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(driver), options=opts), ""


def test_the_page_opens_in_a_real_browser_and_the_slider_moves_the_robots(files, invoke):
    from io import BytesIO

    from PIL import Image

    d = files
    assert invoke("view", d / "g.h5", "--maps", d / "m.h5", "--compare", d / "e.h5", "--out", d / "v.html").exit_code == 0
    browser, why = _browser()
    if browser is None:
        pytest.skip(why)
    try:
        from selenium.webdriver.common.by import By
        from selenium.webdriver.common.keys import Keys

        browser.get((d / "v.html").as_uri())
        assert browser.find_element(By.ID, "stepinfo").text == "step 0 / 40"
        before = browser.get_screenshot_as_png()
        slider = browser.find_element(By.ID, "slider")
        slider.click()  # the middle of the track: about step 20
        slider.send_keys(Keys.END)
        assert browser.find_element(By.ID, "stepinfo").text == "step 40 / 40"
        slider.send_keys(Keys.LEFT * 5)
        assert browser.find_element(By.ID, "stepinfo").text == "step 35 / 40"
        after = browser.get_screenshot_as_png()
        logs = [m for m in browser.get_log("browser") if m["level"] == "SEVERE"]
    finally:
        browser.quit()
    assert not logs, logs  # no script error, no failed request
    a, b = (np.asarray(Image.open(BytesIO(p)).convert("RGB"), np.int16) for p in (before, after))
    assert len(np.unique(a.reshape(-1, 3), axis=0)) > 20  # a drawn map, not a blank page
    assert np.abs(a - b).sum(axis=2).astype(bool).sum() > 500  # the robots moved between the two steps


def test_render_draws_the_chosen_episode_as_a_700_px_gif(files, invoke):
    from PIL import Image, ImageSequence

    d = files
    assert invoke("routers", "build", "--maps", d / "m.h5", "--out", d / "r.h5").exit_code == 0
    r = invoke("render", "--rollouts", d / "g.h5", "--maps", d / "m.h5", "--routers", d / "r.h5", "--episode", "n002-000000",
               "--out", d / "t.png", "--gif", d / "t.gif")
    assert r.exit_code == 0, r.output
    gif = Image.open(d / "t.gif")
    frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert gif.size == (700, 700) and len(frames) == 21  # every 2nd of 41 positions, the last included
    assert not np.array_equal(frames[0], frames[-1])
    r = invoke("render", "--rollouts", d / "g.h5", "--maps", d / "m.h5", "--episode", "n009-000000", "--out", d / "u.png")
    assert r.exit_code == 2 and "no episode n009-000000" in r.output and not (d / "u.png").exists()
