"""The virtual imaging rig as devices of the real rig procedure (``rig acquire --simulate``).

:class:`VirtualRigDevices` hands :func:`~hopperlab.acquisition.rig.acquire_images` the
real stage driver on the pty of a
:class:`~hopperlab.acquisition.virtual.rig.VirtualRig` and the real
:class:`~hopperlab.acquisition.camera.Camera` reading its rendered frames, so a simulated
run goes through the same procedure, drivers and session engine as the lab's; the rig's
arch behind every image is written to ``virtual_truth.csv``. This is the rig's
counterpart of :mod:`hopperlab.acquisition.virtual_bench`.
"""

from hopperlab.acquisition.rig import acquire_images
from hopperlab.acquisition.rig_devices import RigDevices
from hopperlab.fileio import atomic_write_json

__all__ = ["VirtualRigDevices", "run_virtual_rig"]


class VirtualRigDevices(RigDevices):
    """A :class:`VirtualRig`'s stage, camera and calibration as the rig procedure's devices.

    Parameters
    ----------
    config : RigConfig
    rig : VirtualRig, optional
        A started virtual rig (tests inject faults into it; its owner closes it). Default:
        one built from ``config`` (``[simulate]``, the stage kind and zero, the grain), started
        here and stopped by :meth:`close`.
    """

    kind = "virtual-imaging-rig"
    virtual = True

    def __init__(self, config, rig=None):
        super().__init__(config)
        self._own = rig is None
        if rig is None:
            from hopperlab.acquisition.virtual.rig import VirtualRig

            opts = {k: v for k, v in config.simulate.items() if k != "seed"}
            st = config.stage
            stage_options = {"microstep_um": st["microstep_um"]} if st["kind"] == "zaber" else None
            rig = VirtualRig(st["zero_um"], config.grain["diameter_mm"], seed=config.simulate["seed"],
                             stage_kind=st["kind"], stage_options=stage_options, arch_options=opts).start()
        self.rig = rig

    @property
    def stage_port(self):
        return self.rig.stage.port

    def write_calibration(self, path):
        atomic_write_json(path, self.rig.calibration_dict)

    def open_camera(self):
        return self._camera(self.rig.open_camera)

    def clog_at(self, host_time_s):
        """The virtual rig's clog (:class:`~hopperlab.acquisition.virtual.rig.ArchModel`) at that time."""
        return self.rig.arches.clog_at(host_time_s)

    def close(self):
        """Stop the virtual rig if it was built here (idempotent)."""
        if self._own:
            self._own = False
            self.rig.close()


def run_virtual_rig(cfg, run_dir, *, resume=False, progress=False, rig=None):
    """Run the imaging-rig procedure on the virtual rig; return the summary of :func:`acquire_images`.

    Parameters
    ----------
    cfg : RigConfig
    run_dir : path-like
        Run directory (``rig.json`` kind "virtual-imaging-rig").
    resume : bool
        Continue the run in ``run_dir``.
    progress : bool
        Progress on stderr.
    rig : VirtualRig, optional
        Run on this started rig (left running) instead of one built from ``cfg``.
    """
    devices = VirtualRigDevices(cfg, rig)
    try:
        return acquire_images(cfg, run_dir, devices, resume=resume, progress=progress)
    finally:
        devices.close()
