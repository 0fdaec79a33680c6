"""report.html in a real headless Chromium (issue 16 item 5; docs/report.md).

One tiny run each (MP-CargoRobot, 2 + 2 objectives, policies with pick commands; DTLZ2 with
parties of 2 and 3 objectives, so 1 + 3 pair panels and no policies) writes its report through
``evolve(out_dir=...)``. Debian's ``chromium`` loads it offline
with a fresh profile. Oracles: the counts and values in ``front.npz`` (numpy), the page's DOM as
Chromium rendered it (one ``path.point`` per member, placed by plotly's own axes), the hover
labels plotly draws, the screenshot's pixels, and the picks the page's commands make.
Without Chromium the tests skip with the install line, except under CI (``CI`` set), where they fail.
"""

from __future__ import annotations

import html
import html.parser
import itertools
import json
import os
import re
import shlex
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

import mppn_jax
from mppn_jax import cli
from mppn_jax.tools import report
from mppn_jax.runner.config import Config

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
         # the parallel coordinates are WebGL: software GL, which Chromium asks to opt in to
         "--enable-unsafe-swiftshader"]
WINDOW = (1400, 1900)
FRONT_RGB, ARCHIVE_RGB = (0xd6, 0x27, 0x28), (0x9f, 0xb7, 0xd0)

# Appended to a copy of the page: hover every mark of the scatter figure through plotly's own
# Fx.hover and record the label it draws, line by line, and where the two figures lie on the
# page, into <pre id="probe"> (the screenshot then shows the last label).
PROBE = """<script>
(async function () {
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  const gd = document.getElementById("scatter");
  while (!gd._fullLayout || !gd.querySelector(".point")) await sleep(50);
  const out = [];
  for (let c = 0; c < gd._fullData.length; c++) {
    const t = gd._fullData[c];
    for (let p = 0; p < t.x.length; p++) {
      Plotly.Fx.hover(gd, [{curveNumber: c, pointNumber: p}], t.xaxis + t.yaxis);
      await sleep(70);  // past plotly's hover throttle
      const lab = gd.querySelector(".hoverlayer .hovertext");
      out.push(lab ? Array.from(lab.querySelectorAll("text.nums tspan.line")).map((e) => e.textContent) : null);
    }
  }
  // Click the last front mark of the first panel with real mouse events at its pixel: plotly
  // finds the nearest mark, the page's handler fills the copy box and marks the table row.
  Plotly.Fx.unhover(gd);
  const drawn = gd._fullData.filter((t) => t.xaxis === "x" && t.yaxis === "y" && t.x.length);  // no group if empty
  const groups = gd.querySelectorAll(".subplot.xy .trace.scatter");
  const front = groups[drawn.findIndex((t) => t.name.startsWith("front ("))];
  const marks = front.querySelectorAll("path.point"), r = marks[marks.length - 1].getBoundingClientRect();
  const at = {bubbles: true, cancelable: true, view: window, button: 0,
              clientX: (r.left + r.right) / 2, clientY: (r.top + r.bottom) / 2};
  const drag = gd.querySelector(".draglayer .xy .nsewdrag");
  drag.dispatchEvent(new MouseEvent("mousemove", at));
  await sleep(150);
  drag.dispatchEvent(new MouseEvent("mousedown", at));
  drag.dispatchEvent(new MouseEvent("mouseup", at));
  drag.dispatchEvent(new MouseEvent("click", at));
  await sleep(150);
  const box = document.getElementById("pickcmd"), sel = document.querySelector("tr.sel");
  const clicked = {box: box ? box.value : null, row: sel ? sel.id : null};
  const rect = (id) => { const r = document.getElementById(id).getBoundingClientRect();
                         return [r.left, r.top, r.right, r.bottom]; };
  const doc = {labels: out, clicked: clicked, scatter: rect("scatter"), parcoords: rect("parcoords")};
  const pre = document.createElement("pre"); pre.id = "probe"; pre.textContent = JSON.stringify(doc);
  document.body.appendChild(pre);
})();
</script>"""


def _need_chromium():
    if os.path.exists(CHROMIUM):
        return
    msg = ("chromium not found: the report tests need Debian's headless Chromium "
           "(apt-get install -y --no-install-recommends chromium; .ci/run installs it)")
    if os.environ.get("CI"):
        pytest.fail(msg)
    pytest.skip(msg)


def chromium(*args, timeout=240) -> str:
    """Run Chromium headless with a fresh profile; its stdout."""
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        r = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
                           capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"chromium exited {r.returncode}: {r.stderr[-2000:]}"
    return r.stdout


class Points(html.parser.HTMLParser):
    """The scatter marks Chromium rendered: per subplot (``xy``, ``x2y2``, ...), per trace in
    drawing order, the ``(x, y)`` pixel translate of each ``path.point``."""

    def __init__(self):
        super().__init__()
        self.subplots, self._sub, self._depth = {}, None, 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = (a.get("class") or "").split()
        if tag == "g" and len(cls) == 2 and cls[0] == "subplot":
            self._sub = self.subplots.setdefault(cls[1], [])
        elif tag == "g" and cls[:2] == ["trace", "scatter"]:
            self._sub.append([])
        elif tag == "path" and "point" in cls:
            x, y = map(float, re.match(r"translate\(([-\d.e]+),\s*([-\d.e]+)\)", a["transform"]).groups())
            self._sub[-1].append((x, y))


@pytest.fixture(scope="module", params=[("mp_cargorobot", {}), ("dtlz2", {"num_objectives": 5, "partition": [[0, 1], [2, 3, 4]]})],
                ids=["cargorobot", "dtlz2"])
def page(request, tmp_path_factory):
    """A tiny run's folder, results.json, front.npz, its rendered DOM (with the hover probe) and a screenshot."""
    _need_chromium()
    env, options = request.param
    out = str(tmp_path_factory.mktemp(env))
    mppn_jax.evolve(Config(env=env, env_options=options, population_size=8, generations=3, horizon=10, seed=1,
                           progress=False), out_dir=out)
    with open(os.path.join(out, "results.json")) as fh:
        doc = json.load(fh)
    z = dict(np.load(os.path.join(out, "front.npz")))
    report = os.path.join(out, "report.html")
    with open(report, encoding="utf-8") as fh:
        text = fh.read()
    probe = os.path.join(out, "probe.html")
    with open(probe, "w", encoding="utf-8") as fh:
        fh.write(text.replace("</body></html>", PROBE + "</body></html>"))
    shot = os.path.join(out, "report.png")
    dom = chromium(f"--window-size={WINDOW[0]},{WINDOW[1]}", "--virtual-time-budget=60000", f"--screenshot={shot}",
                   "--dump-dom", "file://" + probe)
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert found, "the hover probe did not finish"
    return {"out": out, "doc": doc, "z": z, "text": text, "dom": dom, "shot": shot,
            "probe": json.loads(html.unescape(found.group(1)))}


def _pairs(partition):
    """The panels the page promises (docs/report.md): every pair within a party of up to 4 objectives."""
    return [(i, j) for objs in partition for i, j in itertools.combinations(objs, 2)]


def _archive_rest(z):
    """Rows of the archive whose θ is no front member's (the page marks those once, as front)."""
    return [i for i, p in enumerate(z["archive_params"]) if not (z["params"] == p).all(axis=1).any()]


def _sets(z):
    cons = z["consensus_indices"]
    return [("archive", z["archive_objectives"][_archive_rest(z)]), ("front", z["objectives"]),
            ("consensus", z["objectives"][cons])]


class Refs(html.parser.HTMLParser):
    """Every src/href attribute of the page's tags (script bodies are not tags)."""

    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [(tag, k, v) for k, v in attrs if k in ("src", "href")]


def test_party_pairs_hand_computed():
    assert report.party_pairs([[0, 1], [2, 3, 4]]) == [(0, 0, 1), (1, 2, 3), (1, 2, 4), (1, 3, 4)]
    assert report.party_pairs([[0], [1, 2]]) == [(0, 0, 1), (1, 1, 2)]  # one objective: against the next party's
    assert report.party_pairs([[0]]) == [(0, 0, 0)]
    assert report.party_pairs([[0, 1, 2, 3, 4]]) == [(0, 0, 1), (0, 1, 2), (0, 2, 3), (0, 3, 4)]  # 10 pairs > 6


def test_page_is_self_contained(page):
    refs = Refs()
    refs.feed(page["text"])
    assert refs.refs == []  # nothing fetched: plotly.js and the data are inline
    assert "plotly.js v" in page["text"][:20000]


def test_one_mark_per_member_at_its_raw_values(page):
    z, doc = page["z"], page["doc"]
    parser = Points()
    start, end = page["dom"].index('id="scatter"'), page["dom"].index('id="parcoords"')
    parser.feed(page["dom"][start:end])
    panels = list(parser.subplots.values())
    pairs = _pairs(doc["problem"]["partition"])
    assert len(panels) == len(pairs)
    sets = _sets(z)
    for (i, j), traces in zip(pairs, panels):
        # archive, front, consensus in that order; plotly draws no group for an empty trace
        assert [len(t) for t in traces] == [len(f) for _, f in sets if len(f)], (i, j)
        # Each mark sits where a linear axis puts the member's raw (i, j) objectives: an exact
        # affine fit, x growing with f_i and the pixel y falling as f_j grows.
        px = np.array([p for t in traces for p in t])
        f = np.concatenate([s for _, s in sets])[:, [i, j]].astype(np.float64)
        for axis, sign in ((0, 1), (1, -1)):
            if np.ptp(f[:, axis]) == 0:
                continue
            a, b = np.polyfit(f[:, axis], px[:, axis], 1)
            assert sign * a > 0 and np.max(np.abs(a * f[:, axis] + b - px[:, axis])) < 0.05, (i, j, axis)


def test_parallel_coordinates_rendered_one_axis_per_objective(page):
    dom = page["dom"][page["dom"].index('id="parcoords"'):]
    titles = re.findall(r'<text[^>]*class="axis-title"[^>]*>([^<]*)</text>', dom)
    names = page["doc"]["problem"]["objective_names"]
    assert [t.split(" (")[0] for t in titles] == names
    assert "WebGL is not supported" not in dom


def test_hover_shows_index_raw_values_and_pick_command(page):
    z, names, out = page["z"], page["doc"]["problem"]["objective_names"], page["out"]
    policies = page["doc"]["config"]["env"] == "mp_cargorobot"
    labels = page["probe"]["labels"]
    cons = list(z["consensus_indices"])
    expected = []
    for _ in _pairs(page["doc"]["problem"]["partition"]):
        expected += [("archive", i, i) for i in _archive_rest(z)]
        expected += [("front", i, i) for i in range(len(z["objectives"]))]
        expected += [("consensus", k, c) for k, c in enumerate(cons)]
    assert len(labels) == len(expected) and all(labels)
    for lines, (source, k, row) in zip(labels, expected):
        head = re.match(r"(\w+)\[(\d+)\](?: = front\[(\d+)\])?", lines[0])
        assert head and (head[1], int(head[2])) == (source, k), lines[0]
        f = z["archive_objectives"][row] if source == "archive" else z["objectives"][row]
        assert lines[1:1 + len(names)] == [f"{n} = {float(v):.6g}" for n, v in zip(names, f)], lines
        assert len(lines) == 1 + len(names) + policies  # the command: for policies only
        src = "archive" if source == "archive" else "front"
        if policies:
            assert lines[-1].startswith(f"python -m mppn_jax pick --run {out} --from {src} --index {row} --out ")
        if source == "consensus":
            assert int(head[3]) == row
        if source == "front":
            assert lines[0].endswith("(consensus)") == (row in cons)


def test_the_pages_commands_pick_their_member(page):
    z = page["z"]
    rows = re.findall(r'<tr id="front-(\d+)"[^>]*>(.*?)</tr>', page["dom"], re.S)
    assert [int(i) for i, _ in rows] == list(range(len(z["objectives"])))
    if page["doc"]["config"]["env"] != "mp_cargorobot":
        assert "<code>" not in page["dom"] and 'id="pickbox"' not in page["dom"]  # a test problem: no policies
        assert page["probe"]["clicked"] == {"box": None, "row": None}
        return
    table = [(i, re.search(r"<code>(.*?)</code>", r).group(1)) for i, r in rows]
    rest = _archive_rest(z)
    archive_cmd = page["probe"]["labels"][len(rest) - 1][-1]  # the last archive mark's label
    # Clicking the last front mark put its command in the copy box and marked its row.
    assert page["probe"]["clicked"] == {"box": html.unescape(table[-1][1]), "row": f"front-{len(table) - 1}"}
    for cmd, params in ((html.unescape(table[-1][1]), z["params"][-1]),
                        (archive_cmd, z["archive_params"][rest[-1]])):
        argv = shlex.split(cmd)
        assert argv[:4] == ["python", "-m", "mppn_jax", "pick"]
        assert cli.main(argv[3:]) == 0
        pol = mppn_jax.load_policy(os.path.join(argv[argv.index("--out") + 1], "policy_0.npz"))
        np.testing.assert_array_equal(np.asarray(pol.params), params)


def test_screenshot_shows_the_plots(page):
    import matplotlib.image

    img = matplotlib.image.imread(page["shot"])[..., :3]  # (H, W, 3) in [0, 1]
    assert img.shape[:2] == (WINDOW[1], WINDOW[0])
    assert np.any(img < 0.9, axis=-1).mean() > 0.03, "the screenshot is (nearly) blank"

    def crop(rect):
        left, top, right, bottom = (int(round(v)) for v in rect)
        assert 0 <= top < bottom <= WINDOW[1], f"figure at {rect} not inside the window"
        return img[top:bottom, left:right]

    def count(region, rgb, tol=0.06):
        return int(np.all(np.abs(region - np.asarray(rgb) / 255.0) < tol, axis=-1).sum())

    # The scatter panels: red front discs (8 px; some under a consensus ring), blue-grey archive discs.
    z = page["z"]
    panels, scatter = len(_pairs(page["doc"]["problem"]["partition"])), crop(page["probe"]["scatter"])
    assert count(scatter, FRONT_RGB) > 10 * panels
    assert (count(scatter, ARCHIVE_RGB) > 5 * panels) == bool(_archive_rest(z))
    # The parallel coordinates' WebGL canvas drew the lines, blended by plotly: red ones for the
    # front, grey (black blended) ones for the consensus. Its axes are light grey verticals, the
    # axis text blue-grey: columns near an axis are left out.
    lines = crop(page["probe"]["parcoords"])
    r, g, b = lines[..., 0], lines[..., 1], lines[..., 2]
    axis_cols = np.flatnonzero((np.abs(lines - 1) > 0.05).any(-1).mean(0) > 0.5)
    away = np.ones(lines.shape[1], bool)
    for c in axis_cols:
        away[max(c - 8, 0):c + 9] = False
    red = ((r - g > 0.1) & (r - b > 0.1))[:, away].sum()
    grey = ((np.abs(r - g) < 0.02) & (np.abs(g - b) < 0.02) & (r < 0.75))[:, away].sum()
    n_cons = len(z["consensus_indices"])
    assert len(axis_cols) >= len(page["doc"]["problem"]["objective_names"])
    assert (red > 100) == (len(z["objectives"]) > n_cons), red
    assert (grey > 100) == (n_cons > 0), grey


def test_cli_report_rewrites_the_page(page, tmp_path, capsys):
    target = str(tmp_path / "again.html")
    assert cli.main(["report", "--run", page["out"], "--out", target]) == 0
    with open(target, encoding="utf-8") as fh:
        assert fh.read() == page["text"]  # the page is a function of the run's files alone
    assert cli.main(["report", "--run", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: run:") and "\n" not in err


def test_the_mphv_peak_is_found_and_a_decay_is_one_summary_line():
    from mppn_jax.cli import decay_line
    from mppn_jax.runner.result import mphv_peak

    assert mphv_peak([0.2, 0.74, 0.6, 0.5]) == {"mphv_peak": 0.74, "mphv_peak_generation": 2,
                                                 "mphv_final_over_peak": 0.5 / 0.74}
    assert mphv_peak([0.1, 0.2, 0.2]) == {"mphv_peak": 0.2, "mphv_peak_generation": 2, "mphv_final_over_peak": 1.0}
    assert mphv_peak([np.nan, 0.3, 0.294])["mphv_peak_generation"] == 2
    assert mphv_peak([])["mphv_peak"] is None and mphv_peak(None)["mphv_peak"] is None
    assert decay_line(mphv_peak([0.5, 0.74, 0.5])) == [
        "decayed: the front's MPHV peaked at 0.74 in generation 2 and ended at 0.68 x that (history.png marks the peak)"]
    assert decay_line(mphv_peak([0.5, 0.74, 0.72])) == []  # 0.973 of the peak: not a decay
    assert decay_line({}) == []


def test_the_page_names_the_peak_generation(page):
    h = np.asarray(page["doc"]["history"]["mphv"]) if "history" in page["doc"] else None
    final = page["doc"]["final"]
    if h is not None:
        assert final["mphv_peak_generation"] == int(np.argmax(h)) + 1
    assert f"MPHV peak {final['mphv_peak']:.4g} in generation {final['mphv_peak_generation']}" in page["text"]
