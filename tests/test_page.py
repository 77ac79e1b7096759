"""The demo page: `nmpc-arm compare --out DIR` (make demo) writes DIR/index.html, one self-contained page with
the comparison table of the results JSON, every plot (inline PNG) and the decoupled-vs-coupled replays of
the saved run logs; (marked browser) it loads in headless Chromium without console messages and draws
both arms."""

import base64
import html
import json
import re
from html.parser import HTMLParser

import numpy as np
import pinocchio as pin
import pytest
import umsgpack
from _browser import colour_pixels, load

from nmpc_arm import cli
from nmpc_arm.experiments import compare as compare_module
from nmpc_arm.experiments import report
from nmpc_arm.experiments.compare import compare_rows
from nmpc_arm.experiments.page import PLOTS, plot_color
from nmpc_arm.params import king_louie_arm
from nmpc_arm.runlog import RunLog

NAMES = ("four-state", "nmpc-rti")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`nmpc-arm compare` of the decoupled and the coupled MPC, tiny protocol, oracle estimator."""
    out = tmp_path_factory.mktemp("demo")
    config_cls = compare_module.CompareConfig

    def tiny(controllers, decoupled=None, coupled=None):
        return config_cls(controllers, decoupled, coupled, multi_step_s=0.4, trials=2, hold_s=0.2, pick_trials=1,
                          sweep_kg=(), pick_approach_s=0.2, pick_carry_s=0.2)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(compare_module, "CompareConfig", tiny)
        assert cli.main(["compare", "--plant", "ideal", "--oracle", "--controllers", *NAMES, "--out", str(out),
                         "--json", str(out / "compare.json")]) == 0
    return out, json.loads((out / "compare.json").read_text()), (out / "index.html").read_text()


class _Tables(HTMLParser):
    """Cell texts of every <table>, row by row; the srcdoc of every <iframe>; the src of every <img>."""

    def __init__(self) -> None:
        super().__init__()
        self.rows, self.frames, self.images, self._cell = [], [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "tr":
            self.rows.append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "iframe":
            self.frames.append(a.get("srcdoc", ""))
        elif tag == "img":
            self.images.append(a.get("src", ""))

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.rows[-1].append(self._cell.strip())
            self._cell = None


def _parsed(page: str) -> _Tables:
    p = _Tables()
    p.feed(page)
    return p


def test_page_holds_the_table_of_the_json(demo):
    out, doc, page = demo
    rows = _parsed(page).rows
    assert rows[0] == ["figure", "decoupled (four-state)", "coupled (nmpc-rti)"]
    by_label = {r[0]: r[1:] for r in rows[1:]}
    by = [doc["by_controller"][n] for n in NAMES]
    # figures read straight from the JSON, formatted as the markdown table formats them
    assert by_label["multi-step: end-effector error [cm]"] == [report.fmt(s["multi_step"]["ee_error_cm"]) for s in by]
    assert by_label["solve time mean [ms]"] == [report.fmt(s["solve_time"]["mean_ms"]) for s in by]
    assert by_label["pose2, 2 trials, independent: RP ISO 9283 (mean + 3σ) [cm]"] == [
        report.fmt(s["repeatability"]["poses"][1]["rp_cm"], 3) for s in by]
    assert by_label["fallback steps"] == [str(s["fallback_steps"]) for s in by]
    # and every row of the comparison, in order
    headers, expected = compare_rows(doc)
    assert [r[0] for r in rows[1:]] == [e[0] for e in expected]
    assert rows[1:] == [[e[0], *(c if isinstance(c, str) else report.fmt(c) for c in e[1:])] for e in expected]
    # the markdown table the command printed holds the same cells
    assert all(f"| {' | '.join(r)} |" in (out / "compare.md").read_text() for r in rows[1:])


def test_page_is_self_contained_with_every_plot(demo):
    out, _, page = demo
    assert not re.search(r"""<(script|link|img|iframe)[^>]+(src|href)\s*=\s*["']?(https?:)?//""", page, re.I)
    images = _parsed(page).images
    assert len(images) == len(PLOTS)
    for src, (name, _) in zip(images, PLOTS, strict=True):
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]) == (out / name).read_bytes(), name


def test_page_replays_the_saved_multi_step_runs(demo):
    """The first replay is the two controllers' multi-step run logs: its last keyframe of each arm's elbow is
    Pinocchio's forward kinematics of the log's last joint angles."""
    out, doc, page = demo
    frames = _parsed(page).frames
    assert len(frames) == 2 and all("MeshCat.Viewer" in f for f in frames)
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html.unescape(frames[0]))
    (anim,) = [c for c in map(umsgpack.unpackb, map(base64.b64decode, blobs)) if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    arm = king_louie_arm()
    model = arm.build_model()
    data = model.createData()
    for k, name in enumerate(NAMES):
        rel = f"runs/multi-step/{name}/step.npz"
        assert rel in doc["by_controller"][name]["logs"] and rel in doc["logs"]
        log = RunLog.load(out / rel)
        pin.forwardKinematics(model, data, log["q_true_rad"][-1])
        keys = {tr["name"]: tr["keys"] for tr in clips[f"/meshcat/run{k}/arm/elbow"]["tracks"]}
        np.testing.assert_allclose(keys[".position"][-1]["value"], data.oMi[model.getJointId("elbow")].translation,
                                   atol=1e-12)
        assert keys[".position"][-1]["time"] / clips[f"/meshcat/run{k}/arm/elbow"]["fps"] == pytest.approx(
            log["t_s"][-1] - log["t_s"][0], abs=1e-12)
    for path in doc["logs"]:  # every listed log is there
        assert (out / path).is_file(), path


@pytest.mark.browser
def test_page_loads_without_console_errors_and_draws_both_arms(chromium, demo, tmp_path):
    out, doc, _ = demo
    played = ("Array.from(document.querySelectorAll('iframe')).every(function (f) { var v = f.contentWindow.viewer;"
              " return v && v.animator.duration > 0 && !v.animator.playing; })")  # both replays played to the end
    seen = load(chromium, out / "index.html", tmp_path / "browser", size=(1280, 800), ready_js=played)
    assert seen.ready and seen.problems == []
    top = seen.image  # the first 800 px: the header and the first replay
    assert top.std() > 10.0
    for name in NAMES:  # both arms, each in its plot colour (of 1280 × 800 pixels; legend swatches: 200)
        assert colour_pixels(top, plot_color(doc, name)) > 2000, name
