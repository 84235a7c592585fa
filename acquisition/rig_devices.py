"""How the imaging-rig procedure opens its devices: the real stage and camera of ``rig.toml``.

:func:`~hopperlab.acquisition.rig.acquire_images` is given a :class:`RigDevices` (this one
for the lab, :class:`~hopperlab.acquisition.virtual_rig.VirtualRigDevices` for
``--simulate``) and knows the stage, the camera and the calibration only through it, as
the bench procedure knows its devices through
:class:`~hopperlab.acquisition.bench_devices.BenchDevices`.
"""

from pathlib import Path

from hopperlab.acquisition.camera import Camera
from hopperlab.errors import ConfigError
from hopperlab.fileio import atomic_write

__all__ = ["RigDevices"]


class RigDevices:
    """The rig's devices on hardware; subclassed by the virtual rig.

    ``write_calibration(path)`` writes the camera calibration the run is measured with;
    ``open_stage()`` and ``open_camera()`` return opened drivers
    (:class:`~hopperlab.acquisition.stage.ArduinoStage` or
    :class:`~hopperlab.acquisition.zaber.ZaberStage`, and
    :class:`~hopperlab.acquisition.camera.Camera`); ``close()`` is called once when the
    session ends. A virtual rig (``virtual = True``) also answers ``clog_at(host_time_s)``,
    the arch it showed at that moment (its truth).
    """

    kind = "imaging-rig"
    """``rig.json``'s ``kind``."""
    virtual = False

    def __init__(self, config):
        self.config = config

    @property
    def stage_port(self):
        """The stage's serial port (``[stage] port``)."""
        return self.config.stage["port"]

    def write_calibration(self, path):
        """Check ``[camera] calibration`` and copy it to ``path`` (before the run, not after it)."""
        from hopperlab.imaging.calibration import load_calibration

        cfg = self.config
        cal = cfg.calibration_path()
        if cal is None:
            raise ConfigError(f"{cfg.source}: [camera] 'calibration' is required (the pipeline needs it)")
        load_calibration(cal)  # fail now, not after the run
        atomic_write(path, Path(cal).read_bytes())

    def open_stage(self):
        cfg, port = self.config, self.stage_port
        st = cfg.stage
        if port is None:
            raise ConfigError(f"{cfg.source}: [stage] 'port' is required for a real run (or use --simulate)")
        if st["kind"] == "zaber":
            from hopperlab.acquisition.zaber import ZaberStage

            stage = ZaberStage(port, device=st["device"], axis=st["axis"], microstep_um=st["microstep_um"],
                               baudrate=st["baudrate"], timeout=st["timeout_s"],
                               reconnect_timeout=st["reconnect_timeout_s"])
        else:
            from hopperlab.acquisition.stage import ArduinoStage

            stage = ArduinoStage(port, baudrate=st["baudrate"], timeout=st["timeout_s"],
                                 reconnect_timeout=st["reconnect_timeout_s"])
        return stage.open()

    def open_camera(self):
        return self._camera(None)

    def _camera(self, opener):
        """The configured :class:`Camera`, opened (through ``opener`` when given: the virtual camera)."""
        c = self.config.camera
        camera = Camera(c["source"], width=c["width"], height=c["height"], exposure=c["exposure"],
                        discard_frames=c["discard_frames"], read_retries=c["read_retries"], opener=opener)
        try:
            return camera.open()
        except BaseException:
            camera.close()
            raise

    def close(self):
        """Called once when the session ends (a virtual rig built here stops here)."""
