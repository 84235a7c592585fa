"""Generate ``data_samples/imaging/``: synthetic side views of clogs, their calibration and truth.

Six 640x480 gray JPEG views rendered by :func:`hopperlab.imaging.synth.write_sample_set`
(seeded), ``calibration.json`` and ``truth.csv`` (``h_interface_d``: the renderer's interface
height; ``h_clog_mask_d``: the method on the noise-free grain mask, the value tests compare to).

    python data_samples/make_imaging.py [--out DIR]     # default: rewrites data_samples/imaging/
"""

import argparse
from pathlib import Path

from hopperlab.imaging.synth import write_sample_set

OUT = Path(__file__).resolve().parent / "imaging"
SEED = 0
HEIGHTS_D = [0.3, 1.2, 2.0, 3.1, 4.5, 6.0]
CALIBRATION = {"px_per_mm": 8.0, "diameter_mm": 2.5, "orifice_center_px": [320, 400], "orifice_diameter_d": 5,
               "cone_half_angle_deg": 30, "theta_deg": [-25, 25], "image_size_px": [640, 480],
               "notes": "synthetic side views rendered by hopperlab.imaging.synth.write_sample_set (seed 0)"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    write_sample_set(args.out, CALIBRATION, HEIGHTS_D, shape=(480, 640), seed=SEED, suffix=".jpg")


if __name__ == "__main__":
    main()
