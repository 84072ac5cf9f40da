"""report.html of `quadpend analyze` in a real browser: headless Chromium (Debian's package, installed by
.ci/run), driven through its DevTools protocol with `websockets`.

The page must load with no JavaScript error, every plot must render (a plotly SVG with its traces drawn),
the animation must decode, and a screenshot must not be blank. Set QUADPEND_UPDATE_SCREENSHOT=1 to write the
screenshot the README shows (docs/images/report.png).
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import subprocess
import threading
import urllib.request
from pathlib import Path

import pytest
from conftest import REPO_ROOT
from rosutil import stop

pytest.importorskip("plotly")
websockets_sync = pytest.importorskip("websockets.sync.client")
from test_bags import write_synthetic_run  # noqa: E402

from quadpend_sim.bag.analysis import analyze  # noqa: E402
from quadpend_sim.bag.html_report import markdown_table_to_html  # noqa: E402

README_SCREENSHOT = REPO_ROOT / "docs" / "images" / "report.png"
# Nothing but loopback: no DNS for any other host, no background services of the browser.
CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--disable-extensions",
    "--disable-default-apps", "--metrics-recording-only", "--disable-features=Translate,OptimizationHints,MediaRouter",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", "--remote-debugging-address=127.0.0.1",
    "--remote-debugging-port=0", "--window-size=1200,900",
]


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def test_markdown_table_becomes_an_html_table():
    page = markdown_table_to_html("| metric | a |\n|---|---:|\n| max \\|θ2\\| (rad) | 0.24 |\n\nratio 2.46 <b>\n")
    assert "<th>metric</th><th>a</th>" in page and "<td>max |θ2| (rad)</td><td class=num>0.24</td>" in page
    assert "---" not in page and "<p>ratio 2.46 &lt;b&gt;</p>" in page


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, dict]:
    base = tmp_path_factory.mktemp("report_html")
    write_synthetic_run(base / "bag_mpc", 0.2, with_mpc=True)
    write_synthetic_run(base / "bag_pd", 0.6, with_mpc=False)
    summary = analyze([base / "bag_mpc", base / "bag_pd"], base / "out", labels=["MPC-PD", "PD-PD"])
    return Path(summary["report_html"]), summary


def test_report_html_is_self_contained(report):
    path, summary = report
    page = path.read_text()
    assert re.findall(r"<script[^>]*\bsrc=", page) == []  # plotly.js is inline, nothing is fetched
    markup = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)  # plotly.js' own strings aside
    assert not re.search(r"""(?:src|href)=["']https?://""", markup)
    assert page.count('class="plot"') == len(summary["figures"])
    assert 'src="data:image/gif;base64,' in page and summary["animation_caption"] in page
    assert "<table>" in markup and "0.61" in markup  # the metrics table with the paper's column


class DevTools:
    """One page of a headless Chromium, over the DevTools protocol."""

    def __init__(self, ws_url: str) -> None:
        self.ws = websockets_sync.connect(ws_url, max_size=None, open_timeout=30).__enter__()
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, timeout_s: float = 60.0, **params) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv(timeout=timeout_s))
            if message.get("id") == self.next_id:
                assert "error" not in message, message
                return message["result"]
            self.events.append(message)

    def wait_event(self, method: str, timeout_s: float = 60.0) -> dict:
        for event in self.events:
            if event.get("method") == method:
                return event
        while True:
            message = json.loads(self.ws.recv(timeout=timeout_s))
            self.events.append(message)
            if message.get("method") == method:
                return message

    def evaluate(self, expression: str, timeout_s: float = 60.0):
        result = self.call("Runtime.evaluate", timeout_s, expression=expression, returnByValue=True,
                           awaitPromise=True)
        assert "exceptionDetails" not in result, result
        return result["result"].get("value")

    def close(self) -> None:
        self.ws.close()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (apt-get install chromium; .ci/run installs it)")
    profile = tmp_path_factory.mktemp("chromium_profile")
    proc = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        endpoint = None
        for line in proc.stderr:  # "DevTools listening on ws://127.0.0.1:PORT/devtools/browser/..."
            match = re.search(r"DevTools listening on (ws://127\.0\.0\.1:(\d+)/\S+)", line)
            if match:
                endpoint = f"http://127.0.0.1:{match.group(2)}"
                break
        assert endpoint is not None, "Chromium did not print its DevTools endpoint"
        # keep reading its log, so that a chatty browser never blocks on a full pipe
        threading.Thread(target=proc.stderr.read, daemon=True).start()
        yield endpoint
    finally:
        stop(proc)


def test_report_renders_in_chromium(report, browser, tmp_path):
    from PIL import Image, ImageStat

    path, summary = report
    request = urllib.request.Request(f"{browser}/json/new?about:blank", method="PUT")
    with urllib.request.urlopen(request, timeout=30) as response:
        page = DevTools(json.loads(response.read())["webSocketDebuggerUrl"])
    try:
        page.call("Runtime.enable")
        page.call("Page.enable")
        page.call("Page.navigate", url=path.as_uri())
        page.wait_event("Page.loadEventFired", timeout_s=120)
        plots = page.evaluate("""new Promise(done => setTimeout(() => done(
            Array.from(document.querySelectorAll('div.plot')).map(div => ({
                figure: div.dataset.figure,
                svg: div.querySelectorAll('.main-svg').length,
                traces: div.querySelectorAll('.scatterlayer .trace path.js-line').length,
                drawn: Array.from(div.querySelectorAll('.scatterlayer path.js-line'))
                            .filter(p => (p.getAttribute('d') || '').length > 20).length}))), 500))""")
        gif = page.evaluate("(() => { const i = document.getElementById('animation');"
                            " return [i.complete, i.naturalWidth, i.naturalHeight]; })()")
        page.call("Emulation.setDeviceMetricsOverride", width=1100, height=900, deviceScaleFactor=1, mobile=False)
        page.evaluate("window.scrollTo(0, Array.from(document.querySelectorAll('h2'))"
                      ".find(h => h.textContent === 'Figures').offsetTop - 10)")
        shot = base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"])
    finally:
        page.close()
    errors = [e for e in page.events if e.get("method") == "Runtime.exceptionThrown"
              or (e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert"))]
    assert errors == [], errors[:3]
    assert len(plots) == len(summary["figures"])
    for plot in plots:
        assert plot["svg"] >= 1 and plot["traces"] >= 1 and plot["drawn"] >= 1, plot
    assert gif[0] is True and gif[1] > 100 and gif[2] > 100, gif
    image = Image.open(io.BytesIO(shot)).convert("RGB")
    stats = ImageStat.Stat(image)
    assert image.size == (1100, 900)
    assert max(stats.stddev) > 20 and len(image.getcolors(1 << 20) or []) > 50  # not a blank page
    (tmp_path / "report.png").write_bytes(shot)
    if os.environ.get("QUADPEND_UPDATE_SCREENSHOT") == "1":
        README_SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        small = image.resize((image.width * 2 // 3, image.height * 2 // 3), Image.LANCZOS)
        small.quantize(colors=128).save(README_SCREENSHOT, optimize=True)


def test_animation_is_paced_in_simulated_time():
    from quadpend_sim.bag.analysis import animation_timing

    assert animation_timing(18.8, 2.0, 10, 300) == (2.0, 95)  # one frame per 0.2 s of flight
    speed, frames = animation_timing(300.0, 2.0, 10, 300)  # a 300 s run: faster, never more frames
    assert frames == 300 and speed == pytest.approx(300.0 * 10 / 299)


def test_animation_covers_the_motion_and_the_settling():
    from types import SimpleNamespace

    import numpy as np

    from quadpend_sim.bag import analysis

    t = np.arange(0, 300.0, 0.01)
    state = np.zeros((t.size, 16))
    swing = (t >= 1.0) & (t < 20.0)  # the motion of 1..13 s, swinging on until 20 s
    state[swing, 7] = 0.3 * np.sin(t[swing])
    run = SimpleNamespace(time_s=t, state=state,
                          trajectory=SimpleNamespace(settings=SimpleNamespace(motion_start_s=1.0,
                                                                              motion_duration_s=12.0)))
    start, end, settled = analysis._animation_span([run])
    assert start == 0.0 and settled == pytest.approx(20.0, abs=0.02)
    assert end == pytest.approx(settled + analysis.ANIMATION_SETTLE_MARGIN_S)
    state[-1, 6] = 0.5  # still swinging at the end: the whole run
    assert analysis._animation_span([run]) == (0.0, t[-1], None)


def test_report_captions_the_animation(report):
    _path, summary = report
    caption = summary["animation_caption"]
    assert re.match(r"Simulated time 0\.0–\d+\.\d s of 8\.0 s at \d+(\.\d+)?× real time \(\d+ frames, 10 frames/s",
                    caption), caption
    from PIL import Image

    frames = int(re.search(r"\((\d+) frames", caption).group(1))
    with Image.open(summary["animation"]) as gif:
        assert gif.n_frames == frames
