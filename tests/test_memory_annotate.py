"""memory.annotate end to end: the page in a real headless browser (Debian's chromium driven by Playwright), the
server's refusals of forged requests, concurrent writers, time records and the summary, play mode, and the CLI.

The browser is the system's ``chromium`` (Playwright's own browser download does not work here): when it is missing
and the tests run as root on a Debian machine, the browser fixture installs it with apt; otherwise these tests fail,
they do not skip.
"""

from __future__ import annotations

import http.client
import io
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from envs.ltmb import expert_episode, render_observation
from memory import tokens
from memory.annotate import frames
from memory.annotate.__main__ import main as annotate_main
from memory.annotate.app import create_app
from memory.annotate.screenshot import CHROMIUM, CHROMIUM_ARGS
from memory.annotate.store import TIMES, AnnotationStore
from memory.data.format import ANNOTATIONS
from memory.data.reader import load_dataset
from memory.data.writer import DatasetWriter

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[1]
ENV_KWARGS = {"length": 3}
SEEDS = (0, 1, 2, 3, 4)
UNANNOTATED = (1, 3)  # written without pairs


# ------------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def episodes():
    return [expert_episode("hallway", seed=s, env_kwargs=ENV_KWARGS) for s in SEEDS]


def write_hallway(root: Path, episodes) -> Path:
    """A small dataset of real Hallway expert demonstrations; some without pairs."""
    with DatasetWriter(root, task="hallway", obs_shape=(7, 7, 3), num_actions=7, env_kwargs=ENV_KWARGS) as w:
        for i, ep in enumerate(episodes):
            w.add(ep.observations, ep.actions, None if i in UNANNOTATED else ep.pairs, seed=SEEDS[i])
    return root


@pytest.fixture
def dataset(tmp_path, episodes) -> Path:
    return write_hallway(tmp_path / "hallway-demos", episodes)


class Server:
    """The app in a uvicorn thread on a free loopback port."""

    def __init__(self, root: Path) -> None:
        import uvicorn

        self.store = AnnotationStore(root)
        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        sock.listen(64)
        self.url = f"http://127.0.0.1:{sock.getsockname()[1]}"
        self.server = uvicorn.Server(uvicorn.Config(create_app(self.store), log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [sock]}, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.02)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


@pytest.fixture
def server(dataset):
    s = Server(dataset)
    yield s
    s.stop()


def _install_chromium() -> None:
    """Debian's chromium with apt, as the README's test command may run on a machine without a browser."""
    import shutil

    apt = shutil.which("apt-get")
    if apt is None or not hasattr(os, "geteuid") or os.geteuid() != 0:
        return
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run([apt, "update", "-qq"], env=env, capture_output=True, timeout=900, check=False)
    subprocess.run([apt, "install", "-y", "-qq", "chromium"], env=env, capture_output=True, timeout=1800, check=False)


@pytest.fixture(scope="module")
def browser():
    if not os.path.exists(CHROMIUM):
        _install_chromium()
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"no chromium at {CHROMIUM}: install Debian's browser with `apt-get install -y chromium`")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1400, "height": 820})
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    yield pg
    context.close()
    assert errors == [], f"JavaScript errors on the page: {errors}"


def call(url: str, method: str = "GET", body=None, *, headers=None, raw: bytes | None = None):
    """(status, parsed JSON or bytes) of one request; 4xx/5xx do not raise."""
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    hdrs = {"Content-Type": "application/json"} if body is not None else {}
    hdrs.update(headers or {})
    req = urllib.request.Request(url, data=data, method=method, headers=hdrs)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            status, payload, ctype = r.status, r.read(), r.headers.get("content-type", "")
    except urllib.error.HTTPError as err:
        status, payload, ctype = err.code, err.read(), err.headers.get("content-type", "")
    return status, json.loads(payload) if "json" in ctype else payload


def saved_pairs(root: Path, i: int) -> tuple[list[list[int]], bool]:
    """Demonstration i's pairs and annotated flag as the memory core's loader sees them on disk."""
    ds = load_dataset(root)
    return sorted(ds.pairs_of(i).tolist()), bool(ds.annotated[i])


def open_demo(page, url: str, i: int, length: int) -> None:
    page.goto(f"{url}/#demo={i}")
    page.wait_for_function(f"document.querySelectorAll('#frames .frame').length === {length}")
    page.wait_for_function(f"document.querySelector('#demo-index').value === '{i}'")


def pair_items(page) -> list[list[int]]:
    return page.eval_on_selector_all("#pairs li", "els => els.map(e => [Number(e.dataset.p), Number(e.dataset.q)])")


def wait_saved(page) -> None:
    page.wait_for_function("document.querySelector('#save-state').textContent === 'saved' && app.inflight === 0")


# ----------------------------------------------------------------------------------------- browser: pairs


def test_click_two_frames_remove_undo_and_reload(server, dataset, episodes, page):
    length = len(episodes[1])
    open_demo(page, server.url, 1, length)
    assert page.inner_text("#progress-text") == "3 / 5 demonstrations annotated"
    assert page.inner_text("#annotated-flag") == "not annotated" and pair_items(page) == []
    # the action under each frame, drawn from the stored actions
    names = frames.MINIGRID_ACTIONS
    assert page.eval_on_selector_all("#frames .action", "els => els.map(e => e.textContent)") == [
        names[a] for a in episodes[1].actions
    ]

    page.click('.frame[data-t="2"]')
    assert page.is_visible("#pending") and "p = 2" in page.inner_text("#pending")
    page.click('.frame[data-t="9"]')
    page.wait_for_selector('#pairs li[data-p="2"][data-q="9"]')
    wait_saved(page)
    assert page.locator('#arcs path.arc[data-p="2"][data-q="9"]').count() == 1
    assert saved_pairs(dataset, 1) == ([[2, 9]], True)
    assert page.inner_text("#progress-text") == "4 / 5 demonstrations annotated"
    # the E preview draws E[o_9, o_2] = 1 (memory.tokens positions), and nothing at the transposed entry
    size = 2 * length
    red = page.evaluate(
        """([r, c, n]) => { const cv = document.querySelector('#expert'); const k = cv.width / n;
             const px = cv.getContext('2d').getImageData(Math.floor((c + .5) * k), Math.floor((r + .5) * k), 1, 1).data;
             return [px[0], px[1], px[2]]; }""",
        [tokens.obs_position(9), tokens.obs_position(2), size],
    )
    assert red[0] > 150 and red[1] < 80 and red[2] < 80, red
    assert page.evaluate("app.demo.expert.ones") == [[tokens.obs_position(9), tokens.obs_position(2)]]

    # clicking the later frame first gives the same pair (p <= q)
    page.click('.frame[data-t="7"]')
    page.click('.frame[data-t="4"]')
    page.wait_for_selector('#pairs li[data-p="4"][data-q="7"]')
    wait_saved(page)
    assert saved_pairs(dataset, 1) == ([[2, 9], [4, 7]], True)

    page.keyboard.press("z")  # undo the last add
    page.wait_for_function("document.querySelectorAll('#pairs li').length === 1")
    wait_saved(page)
    assert pair_items(page) == [[2, 9]] and saved_pairs(dataset, 1) == ([[2, 9]], True)

    page.click('#pairs li[data-p="2"][data-q="9"] button.remove')
    page.wait_for_function("document.querySelectorAll('#pairs li').length === 0")
    wait_saved(page)
    assert page.locator("#arcs path.arc").count() == 0
    assert saved_pairs(dataset, 1) == ([], False)  # its last pair removed: unannotated again, as it was
    assert page.inner_text("#progress-text") == "3 / 5 demonstrations annotated"

    page.click("#undo")  # undo the removal
    page.wait_for_selector('#pairs li[data-p="2"][data-q="9"]')
    wait_saved(page)
    assert saved_pairs(dataset, 1) == ([[2, 9]], True)
    page.click('#pairs li[data-p="2"][data-q="9"] button.remove')
    page.wait_for_function("document.querySelectorAll('#pairs li').length === 0")
    wait_saved(page)

    page.reload()
    page.wait_for_function(f"document.querySelectorAll('#frames .frame').length === {length}")
    page.wait_for_function("app.demo !== null && app.demo.index === 1")
    assert pair_items(page) == [] and page.inner_text("#annotated-flag") == "not annotated"
    assert page.locator("#arcs path.arc").count() == 0
    assert saved_pairs(dataset, 1) == ([], False)
    # the other demonstrations were not touched
    for i in (0, 2, 4):
        assert saved_pairs(dataset, i) == (sorted(episodes[i].pairs.tolist()), True)


def test_keyboard_moves_between_demonstrations_and_marks_pairs(server, dataset, episodes, page):
    open_demo(page, server.url, 0, len(episodes[0]))
    assert pair_items(page) == sorted(episodes[0].pairs.tolist())  # the expert's pairs are shown
    page.keyboard.press("]")
    page.wait_for_function("location.hash === '#demo=1' && app.demo && app.demo.index === 1")
    page.wait_for_function(f"document.querySelectorAll('#frames .frame').length === {len(episodes[1])}")
    page.keyboard.press("PageDown")
    page.wait_for_function("app.demo && app.demo.index === 2")
    page.keyboard.press("k")
    page.wait_for_function("app.demo && app.demo.index === 1")
    page.keyboard.press("n")  # next unannotated after 1 is 3
    page.wait_for_function("app.demo && app.demo.index === 3")
    assert page.input_value("#demo-index") == "3"
    # cursor with the arrows, Enter clicks: pair (1, 4)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Enter")
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    assert page.inner_text("#large-caption").startswith("o_4 ")
    page.keyboard.press("Enter")
    page.wait_for_selector('#pairs li[data-p="1"][data-q="4"]')
    wait_saved(page)
    assert saved_pairs(dataset, 3) == ([[1, 4]], True)
    page.click("#clear")  # mark unannotated
    page.wait_for_function("app.demo && app.demo.annotated === false")
    wait_saved(page)
    assert saved_pairs(dataset, 3) == ([], False)
    page.keyboard.press("Control+z")  # undo the replacement
    page.wait_for_selector('#pairs li[data-p="1"][data-q="4"]')
    wait_saved(page)
    assert saved_pairs(dataset, 3) == ([[1, 4]], True)
    page.click("#no-pairs")  # annotated with no pairs: this demonstration needs no memory
    page.wait_for_function("app.demo && app.demo.annotated === true && app.demo.pairs.length === 0")
    wait_saved(page)
    assert saved_pairs(dataset, 3) == ([], True)


def test_two_tabs_keep_both_edits_and_a_stale_replace_is_refused(server, dataset, episodes, page, browser):
    length = len(episodes[0])
    expert = sorted(episodes[0].pairs.tolist())
    other = browser.new_context(viewport={"width": 1400, "height": 820}).new_page()
    try:
        open_demo(page, server.url, 0, length)
        open_demo(other, server.url, 0, length)
        page.click('.frame[data-t="3"]')
        page.click('.frame[data-t="4"]')
        page.wait_for_selector('#pairs li[data-p="3"][data-q="4"]')
        wait_saved(page)
        # the other tab has not seen (3, 4); its own add still lands on top of it
        assert [3, 4] not in pair_items(other)
        other.click('.frame[data-t="5"]')
        other.click('.frame[data-t="6"]')
        other.wait_for_selector('#pairs li[data-p="5"][data-q="6"]')
        wait_saved(other)
        assert pair_items(other) == sorted([*expert, [3, 4], [5, 6]])
        assert saved_pairs(dataset, 0) == (sorted([*expert, [3, 4], [5, 6]]), True)
        # the first tab replaces the whole set from a stale view: refused with a reason, reloaded, nothing written
        before = (dataset / ANNOTATIONS).read_bytes()
        page.click("#clear")
        page.wait_for_function("document.querySelector('#status').textContent.includes('changed since')")
        assert "not saved" in page.inner_text("#save-state")
        page.wait_for_selector('#pairs li[data-p="5"][data-q="6"]')  # it now shows the other tab's pair
        assert (dataset / ANNOTATIONS).read_bytes() == before
        assert saved_pairs(dataset, 0) == (sorted([*expert, [3, 4], [5, 6]]), True)
    finally:
        other.context.close()


def test_time_on_a_demonstration_is_recorded_and_summarized(server, dataset, episodes, page, capsys):
    open_demo(page, server.url, 2, len(episodes[2]))
    for k in range(5):  # a person looking at frames for about 2.5 s
        page.hover(f'.frame[data-t="{k}"]')
        page.wait_for_timeout(500)
    page.keyboard.press("]")  # leaving the demonstration reports its time
    page.wait_for_function("app.demo && app.demo.index === 3")
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        times = json.loads((dataset / TIMES).read_text())["trajectories"] if (dataset / TIMES).exists() else {}
        if "2" in times:
            break
        time.sleep(0.1)
    seconds = times["2"]["annotation_seconds"]
    assert 1.0 <= seconds <= 15.0, seconds
    assert annotate_main(["summary", str(dataset)]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if re.match(r"\s+2\s", line))
    assert f"{seconds:.1f} sec" in row and str(len(episodes[2])) in row
    # the page, now on demonstration 3, may have reported some seconds there too
    assert "Annotation Time" in out and re.search(r"\((1|2) timed\)", out)
    assert annotate_main([str(dataset), "--summary", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["rows"][2]["annotation_seconds"] == seconds and summary["annotated"] == 3


# ------------------------------------------------------------------------------------------ browser: play


def test_play_mode_records_a_demonstration_with_its_collection_time(server, dataset, page):
    page.goto(f"{server.url}/play")
    page.wait_for_function("play.state !== null")
    seed = page.evaluate("play.state.seed")
    # a person who plays like the expert: the same seed gives the same episode
    ep = expert_episode("hallway", seed=seed, env_kwargs=ENV_KWARGS)
    keys = {0: "ArrowLeft", 1: "ArrowRight", 2: "ArrowUp", 5: "Space"}
    page.keyboard.press("s")  # too early: refused with a reason
    page.wait_for_function("document.querySelector('#status').textContent.includes('not over yet')")
    for a in ep.actions.tolist():
        page.keyboard.press(keys[a])
    page.wait_for_function("play.state && play.state.done")
    assert page.evaluate("play.state.success") is True and page.evaluate("play.state.t") == len(ep)
    page.click("#save")
    page.wait_for_selector("#annotate-saved")
    ds = load_dataset(dataset)
    assert len(ds) == len(SEEDS) + 1
    new = ds.episode(len(SEEDS))
    assert torch.equal(new["observation"], torch.from_numpy(ep.observations))
    assert new["action"].tolist() == ep.actions.tolist()
    assert int(ds.seeds[len(SEEDS)]) == seed and not bool(ds.annotated[len(SEEDS)])
    collected = json.loads((dataset / TIMES).read_text())["trajectories"][str(len(SEEDS))]["collection_seconds"]
    assert collected > 0
    page.click("#annotate-saved")  # straight to annotating it
    page.wait_for_url(f"**/#demo={len(SEEDS)}")
    page.wait_for_function(f"typeof app !== 'undefined' && app.demo && app.demo.index === {len(SEEDS)}")
    page.wait_for_function(f"document.querySelectorAll('#frames .frame').length === {len(ep)}")
    assert page.inner_text("#progress-text") == f"3 / {len(SEEDS) + 1} demonstrations annotated"


# --------------------------------------------------------------------------------- the server, no browser


def test_forged_requests_are_refused_with_a_reason_and_touch_nothing(server, dataset, episodes):
    u = server.url
    n0 = len(episodes[0])
    status, state = call(f"{u}/api/demo/0")
    assert status == 200
    side, times = dataset / ANNOTATIONS, dataset / TIMES
    assert not side.exists() and not times.exists()
    refused = [
        (("POST", f"{u}/api/demo/0/pairs", {"p": 0, "q": n0}), 400, f"q >= trajectory length {n0}"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": 5, "q": 2}), 400, "p > q"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": -1, "q": 2}), 400, "p < 0"),
        (("POST", f"{u}/api/demo/9/pairs", {"p": 0, "q": 1}), 404, "demonstration 9 does not exist"),
        (("POST", f"{u}/api/demo/-1/pairs", {"p": 0, "q": 1}), 404, "demonstration -1 does not exist"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": "1", "q": 2}), 422, "p: Input should be a valid integer"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": True, "q": 2}), 422, "p: Input should be a valid integer"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": 1}), 422, "q: Field required"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": 1, "q": 2, "path": "/etc"}), 422, "path: Extra inputs"),
        (("POST", f"{u}/api/demo/0/pairs", {"p": 1, "q": 10**23}), 400, "q is out of range"),
        (("DELETE", f"{u}/api/demo/0/pairs/2/{10**23}", None), 400, "q is out of range"),
        (("PUT", f"{u}/api/demo/0/pairs", {"pairs": [[1, 10**20]], "base": state["version"]}), 400,
         "q is out of range"),
        (("POST", f"{u}/api/play", {"seed": 10**23}), 400, "seed must be an integer in [0, 2^63)"),
        (("DELETE", f"{u}/api/demo/0/pairs/3/2", None), 400, "p > q"),
        (("DELETE", f"{u}/api/demo/0/pairs/0/1", None), 409, "has no pair (0, 1) to remove"),
        (("DELETE", f"{u}/api/demo/1/pairs/0/1", None), 409, "has no pair (0, 1) to remove"),
        (("PUT", f"{u}/api/demo/0/pairs", {"pairs": [[0, 1], [4, n0 + 3]], "base": state["version"]}), 400,
         f"pair (4, {n0 + 3}): q >= trajectory length"),
        (("PUT", f"{u}/api/demo/0/pairs", {"pairs": [[0, 1]], "base": "stale"}), 409, "changed since"),
        (("PUT", f"{u}/api/demo/5/pairs", {"pairs": None, "base": "x"}), 404, "dataset has 5 (0 to 4)"),
        (("POST", f"{u}/api/demo/0/time", {"seconds": -3}), 400, "seconds must be in [0, 600]"),
        (("POST", f"{u}/api/demo/0/time", {"seconds": 1e9}), 400, "seconds must be in [0, 600]"),
        (("POST", f"{u}/api/demo/7/time", {"seconds": 1}), 404, "demonstration 7 does not exist"),
        (("GET", f"{u}/api/demo/0/frame/{n0}", None), 404, f"has no timestep {n0}"),
        (("GET", f"{u}/api/demo/12/frame/0", None), 404, "demonstration 12 does not exist"),
        (("GET", f"{u}/api/demo/0/frame/0?size=huge", None), 422, "size"),
        (("GET", f"{u}/static/../../../etc/passwd", None), 404, None),
    ]
    for (method, url, body), code, reason in refused:
        status, reply = call(url, method, body)
        assert status == code, (method, url, body, status, reply)
        if reason is not None:
            assert reason in reply["detail"], (url, body, reply)
    # writes from another origin, or not as JSON, or to another Host name, are refused too
    status, reply = call(f"{u}/api/demo/0/pairs", "POST", {"p": 0, "q": 1}, headers={"Origin": "http://evil.test"})
    assert status == 403 and "cross-origin" in reply["detail"]
    status, reply = call(f"{u}/api/demo/0/pairs", "POST", raw=b'{"p": 0, "q": 1',
                         headers={"Content-Type": "application/json"})
    assert status == 422 and reply["detail"] == "malformed request: body: not valid JSON (at character 15)", reply
    status, reply = call(f"{u}/api/demo/0/pairs", "POST", raw=b'{"p": 0, "q": 1}',
                         headers={"Content-Type": "text/plain"})
    assert status == 415 and "application/json" in reply["detail"]
    status, _ = call(f"{u}/api/dataset", headers={"Host": "evil.test"})
    assert status == 400
    for loopback in ("[::1]:8000", "localhost:8000", "127.0.0.1"):  # an IPv6 loopback Host is one of ours
        assert call(f"{u}/api/dataset", headers={"Host": loopback})[0] == 200, loopback
    assert call(f"{u}/api/dataset", headers={"Host": "[::2]:8000"})[0] == 400
    assert not side.exists() and not times.exists()  # nothing was written
    ds = load_dataset(dataset)
    assert ds.pairs_of(0).tolist() == sorted(episodes[0].pairs.tolist())
    # and a good request still works
    status, reply = call(f"{u}/api/demo/0/pairs", "POST", {"p": 0, "q": 1})
    assert status == 200 and [0, 1] in reply["pairs"] and side.exists()
    side.write_text("{bad")  # damaged from outside: every page says which file, as JSON
    status, reply = call(f"{u}/api/demo/0")
    assert status == 500 and "the dataset cannot be read" in reply["detail"] and ANNOTATIONS in reply["detail"]


def test_concurrent_writers_from_two_servers_lose_nothing(dataset, episodes):
    """Two server processes on one dataset (the CLI in a subprocess and one in this process), many writers at once."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "memory.annotate", str(dataset), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )
    local = Server(dataset)
    try:
        line = proc.stdout.readline()
        while line and "serving on" not in line:
            line = proc.stdout.readline()
        match = re.search(r"serving on (http://127\.0\.0\.1:\d+)/", line)
        assert match, f"the CLI did not print its address: {line!r} {proc.stderr.read() if proc.poll() else ''}"
        urls = [match.group(1), local.url]
        length = len(episodes[4])
        wanted = [[p, q] for q in range(length) for p in range(q + 1)][:48]
        results = []

        def writer(k: int) -> None:
            for j in range(k, len(wanted), 8):
                p, q = wanted[j]
                results.append(call(f"{urls[j % 2]}/api/demo/4/pairs", "POST", {"p": p, "q": q})[0])

        threads = [threading.Thread(target=writer, args=(k,)) for k in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert results == [200] * len(wanted)
        expected = sorted({*map(tuple, wanted), *map(tuple, episodes[4].pairs.tolist())})
        assert saved_pairs(dataset, 4) == ([list(x) for x in expected], True)  # not one edit lost
        json.loads((dataset / ANNOTATIONS).read_text())  # and the side file is whole
        # replacing against one version: exactly one of several racing writers wins
        version = call(f"{urls[0]}/api/demo/2")[1]["version"]
        codes = []
        racers = [
            threading.Thread(target=lambda k=k: codes.append(
                call(f"{urls[k % 2]}/api/demo/2/pairs", "PUT", {"pairs": [[0, k]], "base": version})[0]))
            for k in range(6)
        ]
        for t in racers:
            t.start()
        for t in racers:
            t.join()
        assert sorted(codes) == [200] + [409] * 5
        pairs, annotated = saved_pairs(dataset, 2)
        assert annotated and len(pairs) == 1 and pairs[0][0] == 0

        # the CLI server killed (SIGKILL) in the middle of a stream of edits: the dataset loads, and holds the state
        # after the last acknowledged edit (or after the one in flight)
        n1 = len(episodes[1])
        ops = [("POST" if (k // n1) % 2 == 0 else "DELETE", k % n1) for k in range(600)]
        expected, state = [], set()
        for method, q in ops:
            state = state | {(0, q)} if method == "POST" else state - {(0, q)}
            expected.append(sorted(state))
        acked = []

        def stream() -> None:
            for method, q in ops:
                url = f"{urls[0]}/api/demo/1/pairs" + ("" if method == "POST" else f"/0/{q}")
                try:
                    status, _ = call(url, method, {"p": 0, "q": q} if method == "POST" else None)
                except (OSError, http.client.HTTPException):
                    return
                if status != 200:
                    return
                acked.append(q)

        streamer = threading.Thread(target=stream)
        streamer.start()
        deadline = time.monotonic() + 60
        while len(acked) < 25 and time.monotonic() < deadline:
            time.sleep(0.005)
        proc.kill()
        streamer.join(30)
        assert 25 <= len(acked) < len(ops), len(acked)
        pairs, _ = saved_pairs(dataset, 1)
        assert [tuple(x) for x in pairs] in (expected[len(acked) - 1], expected[len(acked)])
        json.loads((dataset / ANNOTATIONS).read_text())
    finally:
        local.stop()
        proc.terminate()
        proc.wait(10)


def test_frames_are_the_stored_observations_and_e_comes_from_memory_tokens(server, dataset, episodes, tmp_path):
    from PIL import Image

    u = server.url
    for t in (0, 5):
        status, png = call(f"{u}/api/demo/0/frame/{t}?size=large")
        assert status == 200
        got = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        assert np.array_equal(got, render_observation(episodes[0].observations[t], tile_size=frames.TILE["large"]))
    state = call(f"{u}/api/demo/0")[1]
    E = tokens.expert_matrix(torch.as_tensor(episodes[0].pairs), len(episodes[0]), self_pairs=False)
    assert state["expert"]["ones"] == E.nonzero().tolist() and state["expert"]["size"] == 2 * len(episodes[0])
    assert state["actions"] == episodes[0].actions.tolist()

    # any H x W x 3 uint8 observation (Memory Gym's 84x84 frames) is shown as the image it is
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(6, 84, 84, 3), dtype=np.uint8)
    root = tmp_path / "rgb"
    with DatasetWriter(root, task="rgb-frames-only", obs_shape=(84, 84, 3), num_actions=5) as w:
        w.add(rgb, rng.integers(0, 5, size=6), [[0, 5]])
    other = Server(root)
    try:
        info = call(f"{other.url}/api/dataset")[1]
        assert info["frame_kind"] == "rgb" and info["action_names"] == ["0", "1", "2", "3", "4"]
        assert info["play"] is not None  # no environment registered for it here: said so, not hidden
        got = np.asarray(Image.open(io.BytesIO(call(f"{other.url}/api/demo/0/frame/3")[1])).convert("RGB"))
        assert np.array_equal(got, rgb[3])
        assert call(f"{other.url}/api/demo/0/pairs", "POST", {"p": 2, "q": 4})[0] == 200
        assert saved_pairs(root, 0) == ([[0, 5], [2, 4]], True)
    finally:
        other.stop()


def test_cli_errors_name_the_problem(tmp_path, capsys):
    assert annotate_main([str(tmp_path / "nope")]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    assert annotate_main([str(tmp_path), "--port", "70000"]) == 2
    assert "--port must be in [0, 65535], got 70000" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        annotate_main([str(tmp_path), "--frames", "png"])
    assert exc.value.code == 2 and "invalid choice: 'png'" in capsys.readouterr().err


def test_store_and_helpers_refuse_malformed_input(dataset):
    from memory.annotate.store import Conflict, RequestError, pairs_version
    from memory.annotate.summary import duration

    store = AnnotationStore(dataset)
    version = pairs_version(store.pairs(0))
    for bad, reason in [([[1, 2, 3]], "every pair must be [p, q]"), ("1,2", "pairs must be a list"),
                        ([[1.5, 2]], "p must be an integer"), ([[True, 2]], "p must be an integer")]:
        with pytest.raises(RequestError, match=re.escape(reason)):
            store.put_pairs(0, bad, base=version)
    from memory.data.format import DatasetError, check_pairs

    with pytest.raises(DatasetError, match="trajectory 3: a pair holds a timestep beyond any trajectory's length"):
        check_pairs([[1, 10**20]], 5, trajectory=3)  # past int64: refused, not an OverflowError
    store.put_pairs(0, [[2, 3], [2, 3], [0, 1]], base=version)  # duplicates merge
    assert store.pairs(0) == [[0, 1], [2, 3]]
    with pytest.raises(Conflict, match="changed since"):
        store.put_pairs(0, None, base=version)
    assert store.add_pair(0, 0, 1) is False  # already there: nothing written
    with pytest.raises(RequestError, match="seconds must be a finite number"):
        store.add_annotation_time(0, float("nan"))
    # the thesis' Hallway row: 2 min 9 sec to collect, 5 min 59 sec to annotate 10 demonstrations
    assert duration(129) == "2 min 9 sec" and duration(359) == "5 min 59 sec" and duration(35.9) == "35.9 sec"
    assert frames.frame_kind((84, 84, 3), "uint8") == "rgb" and frames.frame_kind((7, 7, 3), "uint8") == "minigrid"
    with pytest.raises(ValueError, match=r"cannot draw observations of shape \[39\] and dtype float32"):
        frames.frame_kind((39,), "float32")
    with pytest.raises(ValueError, match="not Minigrid"):
        frames.frame_kind((84, 84, 3), "uint8", override="minigrid")
