"""One self-contained ``report.html``: figures embedded (base64 PNG), tables, every run's
parameters and the software versions, so a report can be mailed or archived and still opens in
a browser with no server.
"""

import base64
import html
import json
import platform
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from hopperlab import __version__
from hopperlab.fileio import atomic_write

__all__ = ["Section", "software_versions", "write_report"]

_PACKAGES = ("numpy", "scipy", "pandas", "matplotlib", "soundfile", "opencv-python-headless", "pyserial", "lammps")

_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
figure{margin:1em 0}figure img{max-width:100%;height:auto;box-sizing:border-box;border:1px solid #eee}
figcaption{font-size:.9em;color:#444}code{overflow-wrap:anywhere}
table{display:block;max-width:100%;overflow-x:auto;border-collapse:collapse;font-size:.8em;margin:.5em 0}
td,th{border:1px solid #ddd;padding:2px 6px;text-align:right}th{background:#f4f4f4}
details{margin:.3em 0}pre{font-size:.75em;background:#f8f8f8;padding:.5em;overflow:auto}
@page{size:A4;margin:12mm}
@media print{
body{max-width:none;margin:0;padding:0;font-size:10pt;overflow-wrap:anywhere}
table{display:table;max-width:100%;font-size:6.5pt}
td,th{padding:1px 2px}td{overflow-wrap:anywhere}
th{width:1px;overflow-wrap:anywhere}
pre{white-space:pre-wrap;overflow-wrap:anywhere;overflow:visible}
h2,h3{break-after:avoid}figure,tr{break-inside:avoid}figure img{max-height:230mm}
}
"""

# Marks the page once every image has decoded, so a headless browser test can check it.
_SCRIPT = """
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }
  document.body.setAttribute('data-images-total', imgs.length);
  document.body.setAttribute('data-images-loaded', ok);
});
"""


class Section:
    """A report section: a title, a paragraph, figures (PNG path, caption, CSV behind it), tables and
    notes (one finding per line, listed under the paragraph)."""

    def __init__(self, title, text="", figures=(), tables=(), notes=()):
        self.title = title
        self.text = text
        self.figures = list(figures)
        self.tables = list(tables)
        self.notes = list(notes)


def software_versions():
    """Versions of Python, hopperlab and the scientific stack (None where not installed)."""
    out = {"python": platform.python_version(), "hopperlab": __version__, "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _table_html(df, max_rows=200):
    df = df.head(max_rows)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False):
        cells = []
        for v in row:
            if isinstance(v, float):
                text = "" if v != v else f"{v:.4g}"
            else:
                text = "" if v is None else str(v)
            cells.append(f"<td>{html.escape(text)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def write_report(path, title, sections, runs=(), params=None):
    """Write the report HTML atomically.

    Parameters
    ----------
    path : path-like
        The ``report.html`` to write.
    title : str
    sections : list of Section
    runs : list of Run
        Their ``run.json`` contents are listed (collapsed) at the end.
    params : dict
        The parameters of the analysis, echoed.
    """
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_CSS}</style><script>{_SCRIPT}</script></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             f"<p>Generated {datetime.now(timezone.utc).isoformat(timespec='seconds')} by hopperlab "
             f"{html.escape(__version__)}.</p>"]
    for sec in sections:
        parts.append(f"<h2>{html.escape(sec.title)}</h2>")
        if sec.text:
            parts.append(f"<p>{html.escape(sec.text)}</p>")
        if sec.notes:
            parts.append("<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in sec.notes) + "</ul>")
        for png, caption, csv_name in sec.figures:
            data = base64.b64encode(Path(png).read_bytes()).decode("ascii")
            behind = f" Data: <code>{html.escape(csv_name)}</code>." if csv_name else ""
            parts.append(f"<figure><img alt='{html.escape(Path(png).name)}' src='data:image/png;base64,{data}'>"
                         f"<figcaption>{html.escape(caption)}{behind}</figcaption></figure>")
        for caption, df in sec.tables:
            parts.append(f"<h3>{html.escape(caption)}</h3>{_table_html(df)}")
    if params:
        parts.append("<h2>Parameters of this analysis</h2>")
        parts.append(f"<pre>{html.escape(json.dumps(params, indent=2, default=str))}</pre>")
    if runs:
        parts.append("<h2>Runs</h2>")
        for run in runs:
            parts.append(f"<details><summary>{html.escape(str(run.path))} ({html.escape(run.meta['kind'])}, "
                         f"{len(run.discharges)} discharges)</summary>"
                         f"<pre>{html.escape(json.dumps(run.meta, indent=2, default=str))}</pre></details>")
    parts.append("<h2>Software</h2>")
    parts.append(f"<pre>{html.escape(json.dumps(software_versions(), indent=2))}</pre>")
    parts.append("</body></html>\n")
    atomic_write(path, "".join(parts))
