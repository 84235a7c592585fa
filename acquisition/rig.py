"""The imaging-rig run: for each obstacle height, cycle up / rest / image / down N times.

The run directory (written as it goes; a crash at any moment leaves every completed
image and row readable, and ``resume=True`` continues with the same numbering)::

    RUN/rig.json            configuration, devices, camera settings (atomic; "status" updated)
    RUN/calibration.json    the camera calibration, for ``hopperlab imaging hclog``
    RUN/images/h<h>d/h<h>d_<n>.png   lossless images, one directory per height
    RUN/images.csv          one row per image or fault (IMAGE_COLUMNS), appended and fsynced
    RUN/log.txt             what happened, faults included
    RUN/virtual_truth.csv   --simulate only: the virtual rig's arch behind every image

Each image file is written atomically *before* its row, so a row always names a
complete file; a file without a row (crash in between) is rewritten on resume.

Faults (as on the bench): a limit switch hit, a missing motion-done, a stage port
that vanishes and comes back, or a camera without a frame gives a row with that
``status`` and an empty ``file``, a line in ``log.txt``, a re-home where the position
was lost, and the cycle is done again; more than ``max_consecutive_faults`` in a row,
or a port that does not come back, stops the run with everything saved and a message
saying ``--resume`` continues it.

The stage and the camera come from a :class:`~hopperlab.acquisition.rig_devices.RigDevices`
(the virtual rig's: :mod:`hopperlab.acquisition.virtual_rig`); the run directory's life (no
overwrite, resume, ``status`` in ``rig.json``, ``log.txt``, Ctrl-C and SIGTERM) is the
session engine's (:mod:`hopperlab.acquisition.session`), shared with the bench.
"""

import logging
import time
from datetime import datetime, timezone

from hopperlab import __version__
from hopperlab.acquisition.camera import CameraError, CameraNoFrame
from hopperlab.acquisition.rig_devices import RigDevices
from hopperlab.acquisition.session import Session
from hopperlab.acquisition.stage import StageDisconnected, StageError, StageNotHomed, StageRangeError
from hopperlab.errors import ConfigError, DeviceError
from hopperlab.fileio import atomic_write, atomic_write_json
from hopperlab.rundir.rigtables import IMAGE_COLUMNS, height_dir_name, read_image_rows
from hopperlab.rundir.rigtables import RIG_TRUTH_COLUMNS as TRUTH_COLUMNS

__all__ = ["acquire_images"]

log = logging.getLogger(__name__)


class _RigSession(Session):
    """The rig procedure over the session engine: stage moves, camera captures, ``images.csv``."""

    meta_file = "rig.json"
    holds = ("rig.json", "images.csv")
    subdirs = ("images",)
    label = "rig run"
    unit = ("img", "images")
    first_session = 1
    stamp_host_time = False

    def __init__(self, cfg, run_dir, devices, *, resume, progress):
        self.cfg = cfg
        self.devices = devices
        self.stage = self.camera = None
        super().__init__(run_dir, devices.kind, resume=resume, progress=progress,
                         echo=lambda msg: log.info("%s", msg))

    # -- run directory -----------------------------------------------------------
    def read_meta(self):
        from hopperlab.rundir.meta import read_rig_json

        return read_rig_json(self.dir)

    def write_meta(self):
        self.meta["updated_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        atomic_write_json(self.dir / "rig.json", self.meta)

    def new_meta(self):
        return {"kind": self.kind, "hopperlab_version": __version__,
                "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "geometry": {k: v for k, v in self.cfg.geometry.items()}, "grain": dict(self.cfg.grain),
                "config": self.cfg.to_dict(), "calibration_file": "calibration.json", "sessions": 0}

    def check_resume(self, meta):
        plan = self.cfg.to_dict()
        old = meta.get("config", {}).get("run", {})
        for key in ("heights_d", "delta_h_mm"):
            if old.get(key) != plan["run"][key]:
                raise ConfigError(f"{self.cfg.source}: [run] '{key}' = {plan['run'][key]!r} differs from the run "
                                  f"being resumed ({old.get(key)!r} in {self.dir / 'rig.json'})")
        meta["config"] = plan

    def plan(self):
        rows = read_image_rows(self.dir) if self.resume else []
        self.done = {i: 0 for i in range(len(self.cfg.run["heights_d"]))}
        for r in rows:
            if r["status"] == "ok":
                self.done[int(r["height_index"])] += 1
        self.next_index = max((int(r["index"]) for r in rows), default=-1) + 1
        return sum(self.done.values()), len(self.done) * self.cfg.run["images_per_height"]

    def open_files(self):
        self.rows = self.table("images.csv", IMAGE_COLUMNS)
        self.truth = self.table("virtual_truth.csv", TRUTH_COLUMNS) if self.devices.virtual else None

    def _row(self, **row):
        row.setdefault("session", self.session)
        row["index"] = self.next_index
        self.next_index += 1
        self.rows.write(row)
        return row

    # -- devices -------------------------------------------------------------------
    def open_devices(self):
        dev = self.devices
        dev.write_calibration(self.dir / "calibration.json")
        self.stage = dev.open_stage()
        self.camera = dev.open_camera()
        self.meta["devices"] = {"stage": {"kind": self.cfg.stage["kind"], "port": dev.stage_port},
                                "camera": self.camera.settings}
        self.write_meta()
        self.log(f"stage {self.cfg.stage['kind']} on {dev.stage_port}; camera {self.camera.settings}")

    def close_devices(self, status):
        if status != "complete" and self.stage is not None:
            try:
                self.stage.stop()  # Ctrl-C or a fault may have left the rod moving
            except (DeviceError, OSError) as exc:
                self.log(f"stopping the stage: {exc}")
        for dev in (self.camera, self.stage):
            if dev is not None:
                try:
                    dev.close()
                except (DeviceError, OSError) as exc:
                    self.log(f"closing {type(dev).__name__}: {exc}")
        self.devices.close()

    # -- the cycle ---------------------------------------------------------------------
    def procedure(self, bar):
        cfg, r = self.cfg, self.cfg.run
        speed = r["speed_mm_s"] * 1000.0
        up_um = cfg.stage["up_sign"] * r["delta_h_mm"] * 1000.0
        faults = 0
        for hi, h in enumerate(r["heights_d"]):
            target = cfg.stage_position_um(h)
            at_height = False
            while self.done[hi] < r["images_per_height"]:
                n = self.done[hi]
                try:
                    if not self.stage.homed:
                        self.log("homing the stage")
                        self.stage.home(r["home_speed_mm_s"] * 1000.0)
                        at_height = False
                    if not at_height:
                        self.stage.move_to(target, speed)
                        at_height = True
                        self.log(f"at h = {h:g} d (stage {target:g} um)")
                    self.stage.move_by(up_um, speed)
                    time.sleep(r["rest_s"])
                    self.camera.settle()
                    frame = self.camera.capture()
                    pos = self.stage.position_um()
                    if not self.stage.homed:  # the board rebooted meanwhile: where was the rod?
                        raise StageNotHomed(f"stage: position lost while imaging (board reset); image {n} "
                                            "at this height is taken again")
                    self._save(hi, h, n, frame, pos, target + up_um)
                    self.stage.move_by(-up_um, speed)
                    faults = 0
                    bar.update(1)
                except CameraNoFrame as exc:
                    faults += 1
                    self._fault(hi, h, "no_frame", exc, target + up_um)
                    self._recover_down(up_um, speed)
                except StageDisconnected as exc:
                    if not exc.reconnected:
                        raise DeviceError(f"{exc}; the run is saved, continue it with --resume") from None
                    faults += 1
                    at_height = False
                    self._fault(hi, h, "stage_lost", exc, target + up_um)
                except StageRangeError as exc:
                    raise ConfigError(f"{cfg.source}: h = {h:g} d: {exc} (check [run] heights_d, delta_h_mm "
                                      "and speeds against the stage); the run is saved") from None
                except StageError as exc:
                    faults += 1
                    at_height = False
                    status = {"StageLimitHit": "stage_limit", "StageTimeout": "stage_timeout",
                               "StageReset": "stage_reset"}.get(
                        type(exc).__name__, "stage_error")
                    self._fault(hi, h, status, exc, target + up_um)
                    self.stage.homed = False  # the position is not trusted any more: home again
                if faults > r["max_consecutive_faults"]:
                    raise DeviceError(f"{faults} faults in a row (last: see {self.dir / 'log.txt'}); "
                                      "the run is saved, continue it with --resume")

    def _recover_down(self, up_um, speed):
        """After a camera fault the rod is up: bring it down to the height (or re-home later)."""
        try:
            self.stage.move_by(-up_um, speed)
        except StageError as exc:
            self.log(f"stage: lowering after the camera fault failed: {exc}")
            self.stage.homed = False

    def _fault(self, hi, h, status, exc, target_um):
        """A fault row: ``image`` is the number of the image being worked towards."""
        n = self.done[hi]
        self._row(height_index=hi, obstacle_height_d=h, image=n, host_time_s=time.monotonic(),
                  utc=datetime.now(timezone.utc).isoformat(timespec="microseconds"), target_um=target_um,
                  status=status, note=str(exc).replace("\n", " "))
        self.log(f"fault at h = {h:g} d, image {n}: {status}: {exc}")

    def _save(self, hi, h, n, frame, pos, target_um):
        import cv2

        ok, png = cv2.imencode(".png", frame.image)
        if not ok:
            raise CameraError(f"camera: OpenCV cannot encode a {getattr(frame.image, 'shape', '?')} frame as PNG")
        name = height_dir_name(h)
        rel = f"images/{name}/{name}_{n:04d}.png"
        atomic_write(self.dir / rel, png.tobytes())
        row = self._row(height_index=hi, obstacle_height_d=h, image=n, file=rel, host_time_s=frame.host_time_s,
                        utc=frame.utc, stage_um=pos, target_um=target_um, tip_height_d=self.cfg.tip_height_d(pos),
                        status="ok")
        self.done[hi] += 1
        if self.truth is not None:
            clog = self.devices.clog_at(frame.host_time_s)
            self.truth.write({"index": row["index"], "file": rel, "clog_id": clog.clog_id,
                              "tip_height_d": clog.tip_height_d, "h_clog_d": clog.h_clog_d, "at_tip": clog.at_tip})


def acquire_images(cfg, run_dir, devices=None, *, resume=False, progress=False):
    """Run the imaging-rig procedure into ``run_dir``; return a summary dict.

    Parameters
    ----------
    cfg : RigConfig
    run_dir : path-like
        The run directory (created; must not hold a run unless ``resume``).
    devices : RigDevices, optional
        How to open the stage and the camera (default: the real ones of ``cfg``;
        :func:`~hopperlab.acquisition.virtual_rig.run_virtual_rig` gives the virtual rig's).
    resume : bool
        Continue the run in ``run_dir`` with the same numbering.
    progress : bool
        Progress on stderr (:func:`hopperlab.progress.progress`).

    Returns
    -------
    dict
        ``run_dir``, ``status`` ("complete"), ``images`` (per height index), ``rows``
        (of ``images.csv``), ``sessions``.

    Raises
    ------
    InputError, ConfigError, DeviceError
        With everything taken so far saved; ``rig.json`` says ``"status": "stopped"``.
    """
    devices = RigDevices(cfg) if devices is None else devices
    session = _RigSession(cfg, run_dir, devices, resume=resume, progress=progress)
    status = session.run()
    return {"run_dir": str(run_dir), "status": status, "images": dict(session.done),
            "rows": session.next_index, "sessions": session.session}
