"""Generate ``data_samples/scan/``: a small seeded experiment-like scan of run directories.

Until the virtual bench produces the sample scan, this script stands in for it. The model
is the paper's picture: exponential discharges whose mean mass is enhanced around the
height where the rod-tip gap is s_pk = 2.4 d (DESIGN §6), suppressed as h -> 0 and back to
m∞ far above. Truth is written to ``data_samples/scan_truth.json`` so tests can check the analysis.

    python data_samples/make_scan.py      # rewrites data_samples/scan/
"""

import json
import math
import shutil
from pathlib import Path

import numpy as np

from hopperlab.analysis.geometry import height_from_gap_rod
from hopperlab.rundir.discharges import write_discharges
from hopperlab.rundir.meta import new_run_meta, write_run_json

OUT = Path(__file__).resolve().parent / "scan"
SEED = 20261214
OUTLET_D = 3.2
GRAIN = {"diameter_mm": 2.5, "density_kg_m3": 2500.0, "material": "glass"}
GRAIN_MASS_G = GRAIN["density_kg_m3"] * math.pi / 6 * (GRAIN["diameter_mm"] * 1e-3) ** 3 * 1e3
M_INF_G = 3.0          # mean discharged mass without obstacle [g]
Q_INF_G_S = 10.0       # flow rate during a discharge [g/s]
S_PK_D = 2.4
ENHANCEMENT = 6.0      # peak <m>/m∞ − 1
WIDTH_D = 0.6          # width of the peak in h [d]
CUT_S = 20.0           # strike period: flows longer than this are cut (censored)
N_DISCHARGES = 150
HEIGHTS_D = {0.5: [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.5, 6.0], 1.5: [1.5, 2.5, 3.0, 3.5, 4.0, 5.0]}


def mean_mass(h_d, rod_d):
    h_pk = float(height_from_gap_rod(S_PK_D, OUTLET_D, rod_d))
    suppression = 1.0 - math.exp(-h_d / 0.7)
    return M_INF_G * suppression * (1.0 + ENHANCEMENT * math.exp(-((h_d - h_pk) / WIDTH_D) ** 2)), h_pk


def make_run(path, rng, geometry, mean_m):
    tau = rng.exponential(mean_m / Q_INF_G_S, N_DISCHARGES)
    clogged = tau < CUT_S
    tau = np.minimum(tau, CUT_S)
    mass = np.round(Q_INF_G_S * tau * rng.normal(1.0, 0.05, tau.size), 2)  # balance resolution 0.01 g
    start = np.arange(tau.size) * CUT_S
    table = {"index": np.arange(tau.size), "start_s": start, "duration_s": np.round(tau, 4), "mass_g": mass,
             "grains": np.round(mass / GRAIN_MASS_G, 1), "clogged": clogged, "source": "synthetic"}
    path.mkdir(parents=True)
    write_run_json(path, new_run_meta("virtual-bench", geometry, GRAIN, generator="data_samples/make_scan.py",
                                      seed=SEED, rod_material="glass"))
    write_discharges(path, table)


def main(argv=None):
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help="scan directory to (re)write")
    out = parser.parse_args(argv).out
    if out.exists():
        shutil.rmtree(out)
    rng = np.random.default_rng(SEED)
    truth = {"m_inf_g": M_INF_G, "q_g_per_s": Q_INF_G_S, "s_pk_d": S_PK_D, "runs": {}}
    make_run(out / "reference", rng, {"outlet_d": OUTLET_D, "obstacle": "none"}, M_INF_G)
    truth["runs"]["reference"] = {"mean_mass_g": M_INF_G}
    for rod_d, heights in HEIGHTS_D.items():
        for h in heights:
            m, h_pk = mean_mass(h, rod_d)
            name = f"rod{rod_d:g}_h{h:g}"
            make_run(out / name, rng, {"outlet_d": OUTLET_D, "obstacle": "rod", "obstacle_diameter_d": rod_d,
                                       "obstacle_height_d": h}, m)
            truth["runs"][name] = {"mean_mass_g": m, "h_pk_d": h_pk}
    (out.parent / "scan_truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    print(f"wrote {len(truth['runs'])} runs to {out}")


if __name__ == "__main__":
    main()
