"""The virtual imaging rig: a virtual stage carrying the rod, clogging arches, and a camera that renders them.

- :class:`ArchModel`: the hopper under the rod.  Every motion of the rod breaks the
  clog; once it stops, the grains flow for an exponential time and clog again.  The
  arch forms at the rod tip with probability ``p_tip(h) = 1 / (1 + exp((h - h_pk) / w))``
  (h = tip height above the orifice plane, in d) and then sits at ``h + N(0, σ_tip)``;
  otherwise at the orifice, ``|N(h_orifice, σ_orifice)|`` — the bimodal picture of the
  Supplement (arches at the tip below h_pk, at the orifice above).  Every clog is logged
  with its truth.
- :class:`VirtualCamera`: a stand-in for ``cv2.VideoCapture`` (``isOpened``, ``read``,
  ``grab``, ``set``, ``get``, ``release``) that renders the current clog with
  :func:`hopperlab.imaging.synth.render_side_view`; ``inject("no_frame", n)`` makes the
  next ``n`` reads fail.
- :class:`VirtualRig`: both wired to a :class:`~hopperlab.acquisition.virtual.stage.VirtualStage`.
"""

import collections
import math
import threading
import time

import numpy as np

from hopperlab.acquisition.virtual.stage import VirtualStage
from hopperlab.analysis.geometry import CONE_HALF_ANGLE_DEG

__all__ = ["ArchModel", "VirtualCamera", "VirtualRig", "VIRTUAL_CALIBRATION", "CAMERA_FAULTS"]

# The virtual camera's view (keys of hopperlab.imaging.calibration), for a 240 x 320 image.
VIRTUAL_CALIBRATION = {
    "px_per_d": 10.0,
    "orifice_center_px": [160, 200],
    "orifice_diameter_d": 5.0,
    "cone_half_angle_deg": CONE_HALF_ANGLE_DEG,
    "theta_deg": [-25, 25],
    "image_size_px": [320, 240],
    "notes": "virtual imaging rig (hopperlab.acquisition.virtual.rig)",
}
VIRTUAL_SHAPE = (240, 320)  # numpy (rows, columns) of the calibration's image_size_px

CAMERA_FAULTS = {"no_frame": "read() returns (False, None)"}

Clog = collections.namedtuple("Clog", "clog_id formed_s tip_height_d h_clog_d at_tip")


class ArchModel:
    """Clogging arches under a rod whose tip height follows the stage.

    Parameters
    ----------
    zero_um : float
        Stage position [µm] at which the rod tip is in the orifice plane.
    grain_diameter_mm : float
        d, to turn stage micrometres into grain diameters.
    h_pk_d, width_d : float
        Height [d] where clogs switch from the tip to the orifice, and the width of the switch.
    sigma_tip_d, h_orifice_d, sigma_orifice_d : float
        Spread of tip arches, mean height and spread of orifice arches [d].
    tau_mean_s : float
        Mean flow time between the end of a motion and the clog [s].
    seed : int
    """

    def __init__(self, zero_um, grain_diameter_mm, *, h_pk_d=3.0, width_d=0.3, sigma_tip_d=0.25, h_orifice_d=0.3,
                 sigma_orifice_d=0.15, tau_mean_s=0.005, seed=0):
        self.zero_um = float(zero_um)
        self.grain_um = 1000.0 * float(grain_diameter_mm)
        self.h_pk_d, self.width_d = float(h_pk_d), float(width_d)
        self.sigma_tip_d, self.h_orifice_d, self.sigma_orifice_d = float(sigma_tip_d), float(h_orifice_d), float(sigma_orifice_d)
        self.tau_mean_s = float(tau_mean_s)
        self.rng = np.random.default_rng(seed)
        self.lock = threading.Lock()
        self.clogs = []
        self._flow_until = None  # None: clogged; inf: the rod is moving
        self._pending_tip = math.inf  # tip height [d] where the rod last stopped
        self._clog(time.monotonic(), math.inf)  # the filled hopper starts clogged at the orifice

    def tip_height_d(self, stage_um):
        return (stage_um - self.zero_um) / self.grain_um

    def p_tip(self, h_d):
        """Probability that the arch forms at the rod tip for a tip at height ``h_d`` [d]."""
        return 1.0 / (1.0 + math.exp((h_d - self.h_pk_d) / self.width_d))

    def expected_h_clog_d(self, h_d):
        """⟨h_clog⟩ [d] for a tip at ``h_d`` (the small clipping at 0 left out)."""
        p = self.p_tip(h_d)
        return p * h_d + (1.0 - p) * self.h_orifice_d

    def _clog(self, t, tip_d):
        at_tip = bool(self.rng.random() < self.p_tip(tip_d)) if math.isfinite(tip_d) else False
        if at_tip:
            h = max(tip_d + self.sigma_tip_d * self.rng.standard_normal(), 0.0)
        else:
            h = abs(self.h_orifice_d + self.sigma_orifice_d * self.rng.standard_normal())
        self.clogs.append(Clog(len(self.clogs), t, tip_d if math.isfinite(tip_d) else None, float(h), at_tip))

    def on_motion(self, moving, stage_um, host_time):
        """Hook of :class:`VirtualStage`: the rod started (clog broken) or stopped (flow, then clog)."""
        with self.lock:
            if moving:
                self._flow_until = math.inf
            else:
                self._flow_until = host_time + self.rng.exponential(self.tau_mean_s)
                self._pending_tip = self.tip_height_d(stage_um)

    def state(self, now=None):
        """The current clog (:class:`Clog`), or None while the grains flow."""
        now = time.monotonic() if now is None else now
        with self.lock:
            if self._flow_until is not None:
                if now < self._flow_until:
                    return None
                self._clog(self._flow_until, self._pending_tip)
                self._flow_until = None
            return self.clogs[-1]

    def clog_at(self, host_time):
        """The clog in place at ``host_time`` (monotonic seconds), or None."""
        with self.lock:
            formed = [c for c in self.clogs if c.formed_s <= host_time]
        return formed[-1] if formed else None


class VirtualCamera:
    """A ``cv2.VideoCapture`` look-alike showing the arches of an :class:`ArchModel`.

    Parameters
    ----------
    arches : ArchModel
    calibration : Calibration
        The view (see :data:`VIRTUAL_CALIBRATION`).
    shape : tuple of int
        Native (rows, cols); requests for another resolution are refused, as real cameras do.
    seed : int
        Seed of the rendering (packing and noise differ per clog).
    """

    def __init__(self, arches, calibration, shape=VIRTUAL_SHAPE, seed=0):
        import cv2

        self._cv2 = cv2
        self.arches = arches
        self.calibration = calibration
        self.shape = tuple(shape)
        self.seed = int(seed)
        self.opened = True
        self.exposure = -5.0
        self.auto_exposure = 3.0
        self._faults = collections.deque()
        self._cache = (None, None)
        self.reads = 0
        self.opens = 1

    def inject(self, fault, count=1):
        if fault not in CAMERA_FAULTS:
            raise ValueError(f"unknown camera fault {fault!r}; known: {', '.join(CAMERA_FAULTS)}")
        self._faults.extend([fault] * count)

    def reopen(self):
        """What a fresh ``VideoCapture`` on the same device gives (the opener of :class:`Camera`)."""
        self.opened = True
        self.opens += 1
        return self

    # -- the VideoCapture interface ------------------------------------------------
    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return self.opened

    def release(self):
        self.opened = False

    def set(self, prop, value):
        cv2 = self._cv2
        if prop == cv2.CAP_PROP_EXPOSURE:
            self.exposure = float(value)
            return True
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            self.auto_exposure = float(value)
            return True
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(value) == self.shape[1]
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(value) == self.shape[0]
        return False

    def get(self, prop):
        cv2 = self._cv2
        return {cv2.CAP_PROP_FRAME_WIDTH: float(self.shape[1]), cv2.CAP_PROP_FRAME_HEIGHT: float(self.shape[0]),
                cv2.CAP_PROP_EXPOSURE: self.exposure, cv2.CAP_PROP_AUTO_EXPOSURE: self.auto_exposure}.get(prop, 0.0)

    def grab(self):
        return self.read()[0]

    def read(self):
        if not self.opened:
            return False, None
        if self._faults:
            self._faults.popleft()
            return False, None
        self.reads += 1
        return True, self._render(self.arches.state())

    def _render(self, clog):
        from hopperlab.imaging.synth import render_side_view

        key = ("flow", len(self.arches.clogs)) if clog is None else ("clog", clog.clog_id)
        if self._cache[0] != key:
            h = 0.0 if clog is None else clog.h_clog_d
            seed = self.seed * 100003 + (key[1] * 2 + (key[0] == "flow"))
            view = render_side_view(self.calibration, h, shape=self.shape, seed=seed, color=True)
            self._cache = (key, view.image)
        return self._cache[1].copy()


class VirtualRig:
    """Virtual stage (on a pty) + arch model + virtual camera, started and stopped together.

    Parameters
    ----------
    zero_um : float
        Stage position [µm] with the rod tip in the orifice plane.
    grain_diameter_mm : float
    seed : int
    stage_kind : {"arduino", "zaber"}
        The hopperlab stage firmware (:class:`VirtualStage`) or a Zaber axis
        (:class:`~hopperlab.acquisition.virtual.zaber.VirtualZaber`).
    stage_options, arch_options : dict, optional
        Passed to the virtual stage and to :class:`ArchModel`.
    """

    def __init__(self, zero_um, grain_diameter_mm, *, seed=0, stage_kind="arduino", stage_options=None,
                 arch_options=None):
        from hopperlab.imaging.calibration import calibration_from_dict

        self.calibration_dict = dict(VIRTUAL_CALIBRATION)
        self.calibration = calibration_from_dict(self.calibration_dict, source="virtual rig")
        self.arches = ArchModel(zero_um, grain_diameter_mm, seed=seed, **(arch_options or {}))
        if stage_kind == "zaber":
            from hopperlab.acquisition.virtual.zaber import VirtualZaber

            self.stage = VirtualZaber(on_motion=self.arches.on_motion, **(stage_options or {}))
        else:
            self.stage = VirtualStage(on_motion=self.arches.on_motion, **(stage_options or {}))
        self.camera = VirtualCamera(self.arches, self.calibration, seed=seed)

    def open_camera(self, source):
        """The ``opener`` of :class:`~hopperlab.acquisition.camera.Camera`."""
        return self.camera.reopen()

    def start(self):
        self.stage.start()
        return self

    def close(self):
        self.stage.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()
