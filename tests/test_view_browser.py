"""The viewer in a real browser (headless Chromium): the page of `ninb view` from disk, and the
page of a loopback `ninb serve` (tiny model) from upload to in-betweens. Skipped, with the
reason, where Debian's chromium / chromium-driver or selenium are missing."""

import json
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

import browser
from data_paths import OTHER
from model_fixtures import PYTHON_DIR, WALK, require_fixture, walk_motion

pytestmark = [pytest.mark.browser, pytest.mark.skipif(browser.missing() is not None, reason=str(browser.missing()))]


@pytest.fixture(scope="module")
def driver():
    d = browser.chromium()
    try:
        yield d
    finally:
        d.quit()


def _wait(driver, script, timeout=30.0):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for: {script}")


def _drawn(driver):
    """Wait until the viewer has drawn what it was last asked to (a render after the request)."""
    _wait(driver, "const v = window.ninbViewer; return v && v.stats.firstDrawMs !== null && !v.dirty")
    driver.execute_script("return new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from ninb.view import write_motions_page
    import ninb

    m = walk_motion()
    samples = [m[i * 8:i * 8 + 96] for i in range(2)]
    keys = ninb.Keyframes.from_motion(samples[0], [0, 40, 95])
    return write_motions_page(samples, tmp_path_factory.mktemp("view") / "view.html", keys=keys)


def test_view_page_from_disk_draws_skeletons_and_ghosts_and_scrubs(driver, page):
    from selenium.webdriver.common.keys import Keys

    driver.get(page.resolve().as_uri())
    _drawn(driver)
    assert browser.console_errors(driver) == []
    assert driver.execute_script("return window.ninbViewer.frames") == 96
    marks = driver.find_elements("css selector", ".nv-mark")
    assert len(marks) == 3  # the keys on the timeline
    first = browser.canvas_pixels(driver)
    skel, ghosts = browser.blue(first), browser.pink(first)
    assert skel.sum() > 150, skel.sum()  # the first sample's skeleton is drawn
    assert ghosts.sum() > 150, ghosts.sum()  # and the key poses as ghosts
    # scrubbing: the slider to its end moves the skeleton (the walk goes forward)
    driver.find_element("css selector", ".nv-scrub").send_keys(Keys.END)
    assert driver.execute_script("return window.ninbViewer.frame") == 95
    _drawn(driver)
    last = browser.canvas_pixels(driver)
    moved = browser.blue(last)
    assert moved.sum() > 150
    ya, xa = np.nonzero(skel)
    yb, xb = np.nonzero(moved)
    assert np.hypot(xb.mean() - xa.mean(), yb.mean() - ya.mean()) > 20  # pixels the figure moved
    assert "frame 95 / 95" in driver.find_element("css selector", ".nv-label").text
    # a key mark jumps to its frame
    marks[1].click()
    assert driver.execute_script("return window.ninbViewer.frame") == 40
    # the layout toggle puts the samples on one spot: the second sample's lane offset goes to 0
    lane = driver.execute_script("return window.ninbViewer.offsets[1].length()")
    driver.find_element("css selector", ".nv-layout").click()
    assert lane > 0.3 and driver.execute_script("return window.ninbViewer.offsets[1].length()") == 0
    assert browser.console_errors(driver) == []


def test_view_page_plays_at_the_motions_frame_rate(driver, page):
    driver.get(page.resolve().as_uri())
    _drawn(driver)
    played = driver.execute_script("""
        const v = window.ninbViewer; v.setFrame(0); v.stats.played = []; v.play();
        await new Promise(r => setTimeout(r, 1500));
        v.pause();
        return v.stats.played;""")
    (t0, f0), (t1, f1) = played[0], played[-1]
    assert t1 - t0 > 500, played  # the page ran its animation loop during the second and a half
    # each frame put up is the one due at its time: 30 fps, whatever the drawing rate
    assert (f1 - f0) / ((t1 - t0) / 1000) == pytest.approx(30.0, abs=1.0), played
    assert driver.execute_script("return window.ninbViewer.stats.advanced") >= 2


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tiny_model_dir):
    import os

    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(PYTHON_DIR)}
    proc = subprocess.Popen([sys.executable, "-m", "ninb.cli", "serve", "--model", str(tiny_model_dir), "--port", str(port),
                             "--threads", "1", "--max-steps", "4", "--default-steps", "2", "--log-level", "warning"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    try:
        while not _health(url):
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() - t0 < 120, "server did not become ready"
            time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        proc.wait(30)
        proc.stdout.close()


def _health(url):
    try:
        with urllib.request.urlopen(url + "/health", timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


def _message(driver):
    box = driver.find_element("id", "message")
    return box.text if box.is_displayed() else ""


def test_serve_page_round_trip(driver, server, tmp_path):
    driver.get(server + "/")
    _wait(driver, "return document.body.dataset.ready === '1'")
    assert browser.console_errors(driver) == []
    methods = [o.get_attribute("value") for o in driver.find_elements("css selector", "#method option")]
    model = json.load(urllib.request.urlopen(server + "/v1/model"))
    assert methods == model["methods"]

    # a bad upload: a message, nothing sent, and the server keeps serving
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 zero\n}\n")
    driver.find_element("id", "bvh").send_keys(str(bad))
    _wait(driver, "return !document.getElementById('message').hidden && "
                  "document.getElementById('message').textContent.includes('Could not read')")
    assert "bad.bvh: line 4" in _message(driver) and "OFFSET" in _message(driver)
    assert _health(server)

    # a good one: shown on its timeline, keyed, sampled, viewed, offered for download
    driver.find_element("id", "bvh").send_keys(str(require_fixture(WALK)))
    _wait(driver, "return window.ninbViewer.data && window.ninbViewer.data.motions.length === 1")
    assert _message(driver) == ""
    frames = driver.find_element("id", "frames")
    frames.clear()
    frames.send_keys("0,30")
    driver.execute_script("window.ninbViewer.setFrame(60)")
    driver.find_element("id", "key-here").click()  # a key at the frame shown
    assert frames.get_attribute("value") == "0,30,60"
    assert len(driver.find_elements("css selector", ".nv-mark")) == 3

    # a request the server refuses shows its answer
    steps = driver.find_element("id", "steps")
    steps.clear()
    steps.send_keys("99")
    driver.find_element("id", "go").click()
    _wait(driver, "return document.getElementById('message').textContent.includes('refused')")
    assert "422" in _message(driver) and "steps" in _message(driver)
    refused = browser.console_errors(driver)  # the browser logs the 422 answer itself, and nothing else
    assert len(refused) == 1 and "/v1/jobs" in refused[0]["message"] and "422" in refused[0]["message"], refused

    steps.clear()
    steps.send_keys("2")
    samples = driver.find_element("id", "samples")
    samples.clear()
    samples.send_keys("2")
    driver.find_element("id", "go").click()
    _wait(driver, "return document.querySelectorAll('#downloads a').length === 2", timeout=60)
    assert _wait(driver, "return window.ninbViewer.data.motions.length") == 2
    assert driver.execute_script("return window.ninbViewer.frames") == 61
    links = driver.find_elements("css selector", "#downloads a")
    assert links[0].get_attribute("download") == f"{WALK.stem}_img_00.bvh"
    text = driver.execute_script("return fetch(arguments[0]).then(r => r.text())", links[0].get_attribute("href"))
    assert text.startswith("HIERARCHY") and "Frames: 61" in text.replace("\t", " ")
    _drawn(driver)
    img = browser.canvas_pixels(driver)
    assert browser.blue(img).sum() > 100 and browser.pink(img).sum() > 100
    assert browser.console_errors(driver) == []
    assert _health(server)


# rigs other than the model's: Mixamo (55 joints with fingers, cm, 30 fps), CMU (31 joints, its own unit, 120 fps)
RIGS = {"mixamo": ("mixamo_bvh-python.bvh", 55, "mixamorig:LeftHandIndex1"), "cmu": ("cmu_131_01.bvh", 31, "LFingers")}


def _height(driver, i=0):
    """The i-th motion's figure height in the page at its first frame (metres)."""
    return driver.execute_script("""
        const m = window.ninbViewer.data.motions[arguments[0]], J = m.joints.length;
        let lo = Infinity, hi = -Infinity;
        for (let j = 0; j < J; j++) { lo = Math.min(lo, m.pos[j * 3 + 1]); hi = Math.max(hi, m.pos[j * 3 + 1]); }
        return hi - lo;""", i)


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_view_page_draws_any_rig_in_metres(driver, tmp_path, rig):
    from ninb.io.bvh import load_bvh
    from ninb.view import write_motions_page
    import ninb

    name, joints, _ = RIGS[rig]
    m = load_bvh(require_fixture(OTHER / name))
    m = m[:min(m.n_frames, 128)]
    keys = ninb.Keyframes.from_motion(m, [0, m.n_frames - 1])
    page = write_motions_page([m, m], tmp_path / "view.html", keys=keys)
    driver.get(page.resolve().as_uri())
    _drawn(driver)
    assert browser.console_errors(driver) == []
    assert driver.execute_script("return window.ninbViewer.data.motions[0].joints.length") == joints
    assert 1.0 < _height(driver) < 2.0  # shown in metres whatever the file's unit
    img = browser.canvas_pixels(driver)
    assert browser.blue(img).sum() > 150 and browser.pink(img).sum() > 100


@pytest.mark.parametrize("rig", sorted(RIGS))
def test_serve_page_round_trip_on_another_rig(driver, server, rig):
    name, joints, joint_name = RIGS[rig]
    path = require_fixture(OTHER / name)
    driver.get(server + "/")
    _wait(driver, "return document.body.dataset.ready === '1'")
    driver.find_element("id", "bvh").send_keys(str(path))
    _wait(driver, "return window.ninbViewer.data && window.ninbViewer.data.motions.length === 1")
    assert "not the model's skeleton" in _message(driver) and f"{joints} joints" in _message(driver)
    assert 1.0 < _height(driver) < 2.0
    keys = [int(k) for k in driver.find_element("id", "frames").get_attribute("value").split(",")]
    fps = driver.execute_script("return window.ninbViewer.data.motions[0].fps")
    step = round(fps / 30)
    model = json.load(urllib.request.urlopen(server + "/v1/model"))
    assert len(keys) == 3 and keys[-1] < model["limits"]["max_frames"] and all(k % step == 0 for k in keys), keys
    driver.execute_script("window.ninbViewer.setFrame(arguments[0])", (keys[0] + keys[1]) // 2 + 1)
    driver.find_element("id", "key-here").click()  # on a 120 fps take: the key goes to the model's frame
    after = [int(k) for k in driver.find_element("id", "frames").get_attribute("value").split(",")]
    assert len(after) == 4 and all(k % step == 0 for k in after), after
    samples = driver.find_element("id", "samples")
    samples.clear()
    samples.send_keys("2")
    driver.find_element("id", "go").click()
    _wait(driver, "return document.querySelectorAll('#downloads a').length === 2", timeout=90)
    assert "samples" in _message(driver), _message(driver)
    assert driver.execute_script("return window.ninbViewer.data.motions.map(m => m.joints.length)") == [joints, joints]
    assert driver.execute_script("return window.ninbViewer.frames") == max(after) + 1
    text = driver.execute_script("return fetch(arguments[0]).then(r => r.text())",
                                 driver.find_element("css selector", "#downloads a").get_attribute("href"))
    assert text.startswith("HIERARCHY") and joint_name in text  # the in-between is on the upload's rig
    _drawn(driver)
    img = browser.canvas_pixels(driver)
    assert browser.blue(img).sum() > 100 and browser.pink(img).sum() > 100
    assert browser.console_errors(driver) == []
    assert _health(server)
