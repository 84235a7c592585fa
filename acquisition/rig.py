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
"""

import logging
import os
import time
from datetime import datetime, timezone
from pathlib import Path

from hopperlab import __version__
from hopperlab.acquisition.camera import Camera, CameraError, CameraNoFrame
from hopperlab.acquisition.stage import StageDisconnected, StageError, StageNotHomed, StageRangeError
from hopperlab.errors import ConfigError, DeviceError, HopperlabError, InputError
from hopperlab.fileio import AppendCSV, atomic_write, atomic_write_json
from hopperlab.rundir.rigtables import IMAGE_COLUMNS, height_dir_name, read_image_rows
from hopperlab.rundir.rigtables import RIG_TRUTH_COLUMNS as TRUTH_COLUMNS

__all__ = ["acquire_images"]

log = logging.getLogger(__name__)

class _Log:
    """``log.txt``: one UTC-stamped line per event, flushed and fsynced."""

    def __init__(self, path):
        self._fh = open(path, "a", encoding="utf-8")

    def __call__(self, msg):
        log.info("%s", msg)
        self._fh.write(f"{datetime.now(timezone.utc).isoformat(timespec='milliseconds')} {msg}\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self):
        self._fh.close()


def _open_stage(cfg, port):
    st = cfg.stage
    if port is None:
        raise ConfigError(f"{cfg.source}: [stage] 'port' is required for a real run (or use --simulate)")
    if st["kind"] == "zaber":
        from hopperlab.acquisition.zaber import ZaberStage

        stage = ZaberStage(port, device=st["device"], axis=st["axis"], microstep_um=st["microstep_um"],
                           baudrate=st["baudrate"], timeout=st["timeout_s"], reconnect_timeout=st["reconnect_timeout_s"])
    else:
        from hopperlab.acquisition.stage import ArduinoStage

        stage = ArduinoStage(port, baudrate=st["baudrate"], timeout=st["timeout_s"],
                             reconnect_timeout=st["reconnect_timeout_s"])
    return stage.open()


class _Session:
    def __init__(self, cfg, run_dir, *, resume, virtual, progress):
        self.cfg = cfg
        self.dir = Path(run_dir)
        self.virtual = virtual
        self.progress = progress
        self.stage = self.camera = None
        self._prepare(resume)

    # -- run directory -----------------------------------------------------------
    def _prepare(self, resume):
        d = self.dir
        exists = (d / "rig.json").exists()
        if resume and not exists:
            raise InputError(f"{d}: nothing to resume (no rig.json)")
        if not resume and (exists or (d / "images.csv").exists()):
            raise InputError(f"{d}: already holds a rig run; use --resume to continue it or choose another --out")
        d.mkdir(parents=True, exist_ok=True)
        (d / "images").mkdir(exist_ok=True)
        plan = self.cfg.to_dict()
        if resume:
            import json

            self.meta = json.loads((d / "rig.json").read_text(encoding="utf-8"))
            old = self.meta.get("config", {}).get("run", {})
            for key in ("heights_d", "delta_h_mm"):
                if old.get(key) != plan["run"][key]:
                    raise ConfigError(f"{self.cfg.source}: [run] '{key}' = {plan['run'][key]!r} differs from the run "
                                      f"being resumed ({old.get(key)!r} in {d / 'rig.json'})")
            if self.meta.get("kind") != ("virtual-imaging-rig" if self.virtual else "imaging-rig"):
                raise ConfigError(f"{d}: holds a {self.meta.get('kind')} run; resume it "
                                  f"{'without' if self.virtual else 'with'} --simulate")
            self.meta["config"] = plan
            rows = read_image_rows(d)
        else:
            self.meta = {"kind": "virtual-imaging-rig" if self.virtual else "imaging-rig",
                         "hopperlab_version": __version__,
                         "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                         "geometry": {k: v for k, v in self.cfg.geometry.items()}, "grain": dict(self.cfg.grain),
                         "config": plan, "calibration_file": "calibration.json", "sessions": 0}
            rows = []
        self.done = {i: 0 for i in range(len(self.cfg.run["heights_d"]))}
        for r in rows:
            if r["status"] == "ok":
                self.done[int(r["height_index"])] += 1
        self.next_index = max((int(r["index"]) for r in rows), default=-1) + 1
        self.meta["sessions"] = self.session = int(self.meta.get("sessions", 0)) + 1
        self.meta["status"] = "running"
        self.rows = AppendCSV(d / "images.csv", IMAGE_COLUMNS)
        self.truth = AppendCSV(d / "virtual_truth.csv", TRUTH_COLUMNS) if self.virtual else None
        self.log = _Log(d / "log.txt")
        self.log(f"session {self.session} {'resumed' if resume else 'started'}: "
                 f"{sum(self.done.values())} image(s) already taken of "
                 f"{len(self.done) * self.cfg.run['images_per_height']}")

    def _write_meta(self, status):
        self.meta["status"] = status
        self.meta["updated_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        atomic_write_json(self.dir / "rig.json", self.meta)

    def _row(self, **row):
        row.setdefault("session", self.session)
        row["index"] = self.next_index
        self.next_index += 1
        self.rows.write(row)
        return row

    # -- devices -------------------------------------------------------------------
    def open_devices(self, rig=None):
        cfg = self.cfg
        if rig is not None:
            atomic_write_json(self.dir / "calibration.json", rig.calibration_dict)
            port, opener = rig.stage.port, rig.open_camera
        else:
            cal = cfg.calibration_path()
            if cal is None:
                raise ConfigError(f"{cfg.source}: [camera] 'calibration' is required (the pipeline needs it)")
            from hopperlab.imaging.calibration import load_calibration

            load_calibration(cal)  # fail now, not after the run
            atomic_write(self.dir / "calibration.json", Path(cal).read_bytes())
            port, opener = cfg.stage["port"], None
        self.stage = _open_stage(cfg, port)
        c = cfg.camera
        self.camera = Camera(c["source"], width=c["width"], height=c["height"], exposure=c["exposure"],
                             discard_frames=c["discard_frames"], read_retries=c["read_retries"], opener=opener)
        self.camera.open()
        self.meta["devices"] = {"stage": {"kind": cfg.stage["kind"], "port": port}, "camera": self.camera.settings}
        self._write_meta("running")
        self.log(f"stage {cfg.stage['kind']} on {port}; camera {self.camera.settings}")

    def close(self, status):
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
        self.rows.close()
        if self.truth is not None:
            self.truth.close()
        self._write_meta(status)
        self.log(f"session {self.session} ended: {status}")
        self.log.close()

    # -- the cycle ---------------------------------------------------------------------
    def run(self, rig=None):
        from hopperlab.progress import progress

        cfg, r = self.cfg, self.cfg.run
        speed = r["speed_mm_s"] * 1000.0
        up_um = cfg.stage["up_sign"] * r["delta_h_mm"] * 1000.0
        total = len(self.done) * r["images_per_height"]
        bar = progress(total, initial=sum(self.done.values()), desc="images", unit="img", enabled=self.progress)
        faults = 0
        try:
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
                        self._save(hi, h, n, frame, pos, target + up_um, rig)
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
        finally:
            bar.close()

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

    def _save(self, hi, h, n, frame, pos, target_um, rig):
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
        if rig is not None:
            clog = rig.arches.clog_at(frame.host_time_s)
            self.truth.write({"index": row["index"], "file": rel, "clog_id": clog.clog_id,
                              "tip_height_d": clog.tip_height_d, "h_clog_d": clog.h_clog_d, "at_tip": clog.at_tip})


def acquire_images(cfg, run_dir, *, simulate=False, resume=False, progress=False, rig=None):
    """Run the imaging rig (or the virtual rig) into ``run_dir``; return a summary dict.

    Parameters
    ----------
    cfg : RigConfig
    run_dir : path-like
    simulate : bool
        Run on a :class:`~hopperlab.acquisition.virtual.rig.VirtualRig` built from
        ``cfg.simulate`` (or the one given as ``rig``, which tests use to inject faults).
    resume : bool
        Continue the run in ``run_dir`` with the same numbering.
    progress : bool
        Progress on stderr (:func:`hopperlab.progress.progress`).

    Raises
    ------
    InputError, ConfigError, DeviceError
        With everything taken so far saved; ``rig.json`` says ``"status": "stopped"``.
    """
    own_rig = None
    if simulate and rig is None:
        from hopperlab.acquisition.virtual.rig import VirtualRig

        opts = {k: v for k, v in cfg.simulate.items() if k != "seed"}
        stage_options = {"microstep_um": cfg.stage["microstep_um"]} if cfg.stage["kind"] == "zaber" else None
        own_rig = rig = VirtualRig(cfg.stage["zero_um"], cfg.grain["diameter_mm"], seed=cfg.simulate["seed"],
                                   stage_kind=cfg.stage["kind"], stage_options=stage_options,
                                   arch_options=opts).start()
    try:
        session = _Session(cfg, run_dir, resume=resume, virtual=simulate or rig is not None, progress=progress)
        status = "stopped"
        try:
            session.open_devices(rig)
            session.run(rig)
            status = "complete"
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        except (HopperlabError, OSError) as exc:
            session.log(f"stopped: {exc}")
            raise
        finally:
            session.close(status)
    finally:
        if own_rig is not None:
            own_rig.close()
    return {"run_dir": str(run_dir), "status": status, "images": dict(session.done),
            "rows": session.next_index, "sessions": session.session}
