"""Side-view images of clogs -> arch height h_clog (Supplement, "Imaging clogged arches").

- :func:`measure_hclog` (one decoded image), :func:`measure_files` (a batch with per-image errors),
  :func:`~hopperlab.imaging.batch.hclog_batch` (a batch with p(h_clog): what ``imaging hclog`` prints)
- :mod:`hopperlab.imaging.rig_run`: an imaging-rig run's images -> its h_clog tables (``rig hclog``)
- :func:`load_calibration` / :class:`Calibration` (JSON or TOML)
- :mod:`hopperlab.imaging.synth`: synthetic side views with a known interface height
- :func:`hclog_histogram`: p(h_clog) over a set of images

OpenCV is imported inside the functions, so importing this package stays light.
"""

from hopperlab.imaging.batch import measure_files
from hopperlab.imaging.calibration import Calibration, calibration_from_dict, load_calibration
from hopperlab.imaging.distribution import hclog_histogram
from hopperlab.imaging.hclog import measure_hclog, measure_hclog_mask, read_image

__all__ = [
    "Calibration",
    "calibration_from_dict",
    "load_calibration",
    "measure_hclog",
    "measure_hclog_mask",
    "measure_files",
    "read_image",
    "hclog_histogram",
]
