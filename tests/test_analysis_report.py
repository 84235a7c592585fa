import re
import shutil
import subprocess
import tempfile

import pytest

from hopperlab.analysis.compare import compare_runs


@pytest.fixture(scope="module")
def report(data_samples, tmp_path_factory):
    scan = data_samples / "scan"
    out = tmp_path_factory.mktemp("report")
    result = compare_runs(sorted(p for p in scan.iterdir() if p.is_dir()), [scan / "reference"],
                          "obstacle_height_d", out, n_boot=50)
    return out, result


def test_report_is_self_contained(report):
    out, result = report
    text = (out / "report.html").read_text()
    assert text.count("data:image/png;base64,") == len(result["figures"]) == 4
    assert not re.search(r"""src=['"](?!data:)""", text)  # nothing fetched from disk or network
    for name in ("summary.csv", "scan.csv", "peaks.csv"):
        assert name in text and (out / name).stat().st_size > 0
    assert "numpy" in text and "rod0.5_h2.5" in text


def test_report_renders_in_headless_chromium(report):
    out, result = report
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    assert browser, "chromium is installed by the Makefile (APT_PKGS)"
    with tempfile.TemporaryDirectory() as profile:
        r = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                            "--disable-background-networking", "--disable-component-update", "--disable-sync",
                            f"--user-data-dir={profile}", "--virtual-time-budget=10000", "--dump-dom",
                            (out / "report.html").as_uri()], capture_output=True, text=True, timeout=120)
    body = re.search(r"<body[^>]*>", r.stdout)
    assert body, r.stderr[-500:]
    total = int(re.search(r'data-images-total="(\d+)"', body.group(0)).group(1))
    loaded = int(re.search(r'data-images-loaded="(\d+)"', body.group(0)).group(1))
    assert total == loaded == len(result["figures"])


# -- layout: tables inside the page at 1280 px, and on A4 paper ------------------------------------------------
# Appended to a copy of the report (the report itself stays untouched): records the page width and, for every
# table, its box (left, right) and its content width against its box width.
_MEASURE = """<script>
window.addEventListener('load', function () {
  var page = document.documentElement, rows = [], t = document.querySelectorAll('table');
  for (var i = 0; i < t.length; i++) {
    var r = t[i].getBoundingClientRect();
    rows.push([r.left, r.right, t[i].scrollWidth, t[i].clientWidth].map(Math.round).join(','));
  }
  document.body.setAttribute('data-page-width', page.clientWidth);
  document.body.setAttribute('data-page-scroll-width', page.scrollWidth);
  document.body.setAttribute('data-tables', rows.join(';'));
});
</script>"""
A4_CONTENT_PX = 703  # 210 mm - 2 x 12 mm (the @page margin) at 96 CSS px per inch


def _chromium(*args, timeout=120):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    assert browser, "chromium is installed by the Makefile (APT_PKGS)"
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                               "--no-first-run", "--disable-background-networking", "--disable-component-update",
                               "--disable-sync", "--hide-scrollbars", f"--user-data-dir={profile}", *map(str, args)],
                              capture_output=True, text=True, timeout=timeout)


def _measure(html_path, width_px, tmp_path, *, as_printed=False):
    """(page width, page scroll width, [(left, right, content width, box width) per table]) at ``width_px``."""
    text = html_path.read_text()
    if as_printed:  # lay the page out with its print rules, on a viewport as wide as the A4 text column
        assert "@media print" in text
        text = text.replace("@media print", "@media all")
    probe = tmp_path / f"probe_{width_px}_{int(as_printed)}.html"
    probe.write_text(text.replace("</body>", _MEASURE + "</body>"))
    r = _chromium(f"--window-size={width_px},1000", "--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    body = re.search(r"<body[^>]*>", r.stdout)
    assert body, r.stderr[-500:]
    attr = dict(re.findall(r'(data-[a-z-]+)="([^"]*)"', body.group(0)))
    tables = [tuple(int(v) for v in row.split(",")) for row in attr["data-tables"].split(";") if row]
    return int(attr["data-page-width"]), int(attr["data-page-scroll-width"]), tables


@pytest.fixture(scope="module")
def wide_report(data_samples, tmp_path_factory):
    """The scan report plus a table wider than the page, as the peaks table is: long column names."""
    import pandas as pd

    from hopperlab.analysis.report import Section

    scan = data_samples / "scan"
    out = tmp_path_factory.mktemp("wide_report")
    wide = pd.DataFrame({f"normalised_quantity_{i:02d}_d": [0.0123456 * i, 2.5 + 0.1 * i] for i in range(14)})
    wide.insert(0, "run", ["rod0.5_h2.5", "reference"])
    compare_runs(sorted(p for p in scan.iterdir() if p.is_dir()), [scan / "reference"], "obstacle_height_d", out,
                 n_boot=50, extra_sections=[Section("A wide table", "15 columns.", tables=[("wide", wide)])])
    return out / "report.html"


def test_tables_stay_inside_the_page_at_1280px(wide_report, tmp_path):
    width, scroll_width, tables = _measure(wide_report, 1280, tmp_path)
    assert width == 1280 and len(tables) >= 3
    assert scroll_width <= width  # the page itself never scrolls sideways
    for left, right, content, box in tables:
        assert 0 <= left and right <= width, tables
    # the wide table's columns are all there, scrolling inside its own box
    assert max(content - box for _, _, content, box in tables) > 1000, tables
    shot = tmp_path / "report_1280.png"
    r = _chromium("--window-size=1280,1600", f"--screenshot={shot}", wide_report.as_uri())
    assert shot.exists(), r.stderr[-500:]
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[1] == 1280
    # the body is centred with white margins: nothing (no table border or cell) drawn in the right one
    assert pixels[:, 1200:, :3].min() > 0.99


def test_report_prints_on_a4_with_every_column(wide_report, tmp_path):
    width, scroll_width, tables = _measure(wide_report, A4_CONTENT_PX, tmp_path, as_printed=True)
    assert scroll_width <= width
    for left, right, content, box in tables:
        assert 0 <= left and right <= width, tables
        assert content <= box + 1, tables  # paper cannot scroll: cells wrap, no column is cut
    pdf = tmp_path / "report.pdf"
    r = _chromium("--no-pdf-header-footer", f"--print-to-pdf={pdf}", wide_report.as_uri())
    assert pdf.exists(), r.stderr[-500:]
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF")
    boxes = {tuple(round(float(v)) for v in m) for m in
             re.findall(rb"/MediaBox\s*\[\s*0 0 ([\d.]+) ([\d.]+)\s*\]", data)}
    assert boxes == {(595, 842)}  # every page A4 portrait (210 x 297 mm in points)


def test_confidence_is_a_parameter_of_compare(report, data_samples, tmp_path):
    """The level echoed in scan.json is the one used: a 50 % interval lies inside the 95 % one."""
    import json

    out95, result95 = report
    scan = data_samples / "scan"
    result50 = compare_runs(sorted(p for p in scan.iterdir() if p.is_dir()), [scan / "reference"],
                            "obstacle_height_d", tmp_path, n_boot=50, confidence=0.5)
    assert json.loads((tmp_path / "scan.json").read_text())["params"]["confidence"] == 0.5
    assert json.loads((out95 / "scan.json").read_text())["params"]["confidence"] == 0.95
    a, b = result50["scan"].set_index("run"), result95["scan"].set_index("run")
    assert list(a.index) == list(b.index)
    assert (a["m_norm"] == b["m_norm"]).all()  # the estimate does not depend on the level
    assert (a["m_norm_low"] > b["m_norm_low"]).all() and (a["m_norm_high"] < b["m_norm_high"]).all()
    # the report names the level its intervals were drawn at: none says 95 % of a 50 % interval
    html50, html95 = (tmp_path / "report.html").read_text(), (out95 / "report.html").read_text()
    for level, html in (("50", html50), ("95", html95)):
        assert f"{level} % χ² intervals" in html and f"&lt;m&gt; g [{level}% CI]" in html
        assert f"k of P(m) [{level}% CI]" in html and f"p clog/grain [{level}% CI]" in html
    assert "95 % χ²" not in html50 and "[95% CI]" not in html50
    assert "the two means above 0.67)" in html50 and "the two means above 1.96)" in html95
