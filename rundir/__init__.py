"""The run directory's file formats: one module owns each file's columns, reader and writer.

A run directory holds one configuration (one h, D, outlet, μ, material...). Producers and
consumers read and write its files through this package, so a column is named in one place.
Readers skip a torn last line of an append-only file and raise
:class:`~hopperlab.errors.InputError` naming the file on a corrupt one; writers go through
:mod:`hopperlab.fileio` (whole files atomically, temp + fsync + rename; logs appended a row at a
time and fsynced), so a crash at any moment leaves every completed row readable.

========================  ===========================  ==========================================  =============
file                      written by                   read by                                     owner
========================  ===========================  ==========================================  =============
**every run**
``run.json``              acquisition.runner, sim.run  audio.bench_run, audio.live, analysis,      ``meta``
                                                       sim.sweep
``discharges.csv``        audio.bench_run, sim.run,    analysis (stats, compare, merge, report),   ``discharges``
                          analysis.merge               sim.sweep
**bench** (and virtual bench)
``hammer.csv``            acquisition.runner           audio.bench_run, audio.live                 ``benchlogs``
``balance.csv``           acquisition.runner           audio.bench_run, audio.live                 ``benchlogs``
``clock.csv``             acquisition.runner           audio.bench_run, audio.live                 ``benchlogs``
``audio/audio_NNNN.wav``  acquisition.microphone       audio.bench_run, audio.live                 ``benchlogs``
``virtual_truth.csv``     acquisition.virtual_bench    tests                                       ``benchlogs``
``analysis.json``         audio.bench_run              the operator (summary of the reduction)     —
``log.txt``               acquisition.runner           the operator; the runner; audio.live        —
**imaging rig**
``rig.json``              acquisition.rig              analysis.arches                             ``meta``
``calibration.json``      acquisition.rig              imaging.rig_run                             imaging.calibration
``images/h<h>d/*.png``    acquisition.rig              imaging.rig_run                             ``rigtables``
``images.csv``            acquisition.rig              imaging.rig_run                             ``rigtables``
``virtual_truth.csv``     acquisition.rig              tests                                       ``rigtables``
``hclog_images.csv``      imaging.rig_run              analysis.arches                             ``rigtables``
``hclog_by_height.csv``   imaging.rig_run              analysis.arches, analysis.compare           ``rigtables``
``p_hclog_by_height.csv`` imaging.rig_run              analysis.arches                             ``rigtables``
``log.txt``               acquisition.rig              the operator                                —
**twin**
``snapshots/clog_*.npz``  sim.hopper                   analysis.clog_structure                     ``snapshots``
``analysis/`` (clog       analysis.clog_structure      analysis.clog_structure, .scan_structure,   ``structure``
structure: 3 files)                                    sim.sweep, bench/studies/keep.py
``checkpoint/``           sim.hopper                   sim.hopper on ``--resume``                  sim.hopper
``log.lammps``            LAMMPS                       the operator                                —
``replica.json``          sim.sweep (a sweep's runs)   sim.sweep                                   sim.sweep
========================  ===========================  ==========================================  =============

The owners without a module here keep their format to themselves: the camera calibration is a
document of the imaging method (also given on the command line), the checkpoint is the twin's
private restart state, ``replica.json`` a sweep's bookkeeping, and the logs and
``analysis.json`` are read by people.

Importing this package loads nothing; import the module you need
(``from hopperlab.rundir.discharges import load_run``).
"""

__all__ = []
