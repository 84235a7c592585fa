"""The shared analysis path: discharge table, statistics, geometry, scans and figures.

Bench and twin both write a run directory (DESIGN §3); everything here reads it through
its formats' owner, :mod:`hopperlab.rundir`.
This package imports none of the job packages (acquisition, audio, imaging, friction, sim).
"""
