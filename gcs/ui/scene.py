"""The 3D view: the vehicle's attitude, its rotors' commands and failures, and a
clear mark when what it shows is not live.

The vehicle is drawn as arms, a nose marker and four numbered rotors; a rotor's colour
follows its command (dark at 1000 us, bright at 2000 us) and turns red when an active
change event names that motor with lost effectiveness. With the link lost, or no
telemetry sample for a while, the model turns grey and see-through and a label over it
says why and for how long (``LINK LOST 4.2 s``); when the station stops it says
``STATION STOPPED``.

Frames, stated once: the vehicle reports ZYX Euler angles (roll phi, pitch theta, yaw
psi, rad) of the FRD body frame (x forward, y right, z down) in the NED world frame,
``R_ned_frd = Rz(psi) Ry(theta) Rx(phi)`` (``gcs.controller.rotations``). viser's world
is z-up; the dashboard's world is x north, y west, z up (``W``), and the model is drawn
in the body's FLU frame (x forward, y left, z up). Both conversions are the same 180°
turn about x, ``D = diag(1, -1, -1)``, so ``R_w_flu = D R_ned_frd D``; as a quaternion
(wxyz) that conjugation keeps w and x and negates y and z.

One view per browser tab (``SceneView`` is built on a client's own scene API,
``client.scene``, viser 1.1): each tab draws the vehicle it looks at, and with several
vehicles two tabs show two vehicles. What a tab costs: building its view sends about 30
messages once (the ground, the model, the labels); then each push sends only what
changed. The orientation goes when it moved by more than ``ATTITUDE_STEP_RAD`` (0.1°,
below what the eye sees on a 0.45 m model), a rotor's colour when it crosses one of
``ROTOR_LEVELS`` steps of command (100 us each: a hovering rotor's jitter does not repaint
it at every push), the mark's label while its age counts. At the dashboard's 4 pushes a
second a live tab gets at most 4 orientation messages a second plus the rotors' crossings:
measured on the simulated vehicle hovering with its multisine on, 7 to 9 messages a
second per tab (20 without the steps: every push repainted every rotor), a few tens of
bytes each, the same with 20 tabs; a vehicle at rest costs nothing. ``messages`` counts
them.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from gcs.controller.frames import geometry
from gcs.controller.rotations import quaternion_from_euler
from gcs.ui import format as fmt

ARM_LENGTH_M = 0.225  # half the paper's 0.45 m frame diameter
MOTOR_FAILED_RGB = (230, 30, 30)
MOTOR_IDLE_RGB = (60, 60, 70)  # 1000 us
MOTOR_FULL_RGB = (120, 230, 255)  # 2000 us
MOTOR_UNKNOWN_RGB = (150, 150, 150)
FROZEN_RGB = (170, 170, 175)
FROZEN_OPACITY = 0.35
GROUND_Z = -0.25
ROTOR_LEVELS = 10
"""A rotor's colour moves in this many steps from 1000 to 2000 us (100 us each)."""
ATTITUDE_STEP_RAD = math.radians(0.1)
"""The smallest turn of the model that is sent to a tab."""


def attitude_wxyz(attitude_rad: Sequence[float] | None) -> np.ndarray:
    """The drawn model's orientation in the dashboard's world, ``R_w_flu = D R_ned_frd D``
    (module docstring) as a unit wxyz quaternion; level when the attitude is unknown or
    not finite."""
    if attitude_rad is None or not all(math.isfinite(a) for a in attitude_rad):
        return np.array([1.0, 0.0, 0.0, 0.0])
    w, x, y, z = quaternion_from_euler(*attitude_rad)  # R_ned_frd
    q = np.array([w, x, -y, -z])
    if q[0] < 0:  # one of the two equal quaternions, w >= 0
        q = -q
    return q / np.linalg.norm(q)


def active_events(events: Iterable[Any]) -> list[Any]:
    """The events in force (not cleared), newest onset first."""
    return sorted((e for e in events if getattr(e, "active", True)),
                  key=lambda e: e.onset_t, reverse=True)


def failed_motors(events: Iterable[Any]) -> set[int]:
    """Motors whose newest event in force says their effectiveness fell (or changed
    by an unknown amount)."""
    newest: dict[int, Any] = {}
    for e in active_events(events):
        if e.motor is not None and e.motor not in newest:
            newest[e.motor] = e
    return {m for m, e in newest.items()
            if e.relative_change is None or not e.relative_change >= 0}


def motor_color(command_us: float | None, failed: bool = False) -> tuple[int, int, int]:
    """A rotor's RGB: red when failed, else dark (1000 us) to bright (2000 us) in
    ``ROTOR_LEVELS`` steps."""
    if failed:
        return MOTOR_FAILED_RGB
    if command_us is None or not math.isfinite(command_us):
        return MOTOR_UNKNOWN_RGB
    f = min(1.0, max(0.0, (command_us - 1000.0) / 1000.0))
    f = round(f * ROTOR_LEVELS) / ROTOR_LEVELS  # a step, not every jitter of the command
    return tuple(round(a + f * (b - a)) for a, b in zip(MOTOR_IDLE_RGB, MOTOR_FULL_RGB,
                                                         strict=True))


def frozen_label(word: str, age_s: float | None) -> str:
    """``LINK LOST 4.2 s``, ``NO TELEMETRY 0.8 s``, ``STATION STOPPED``."""
    return word if age_s is None else f"{word} {fmt.duration(age_s)}"


def turned_rad(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> float:
    """The angle between two unit quaternions' orientations (rad)."""
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(a_wxyz, b_wxyz)))))


class SceneView:
    """One tab's 3D view, built on ``scene`` (a viser client's scene API), showing the
    vehicle its tab looks at; safe to push from several threads (one at a time)."""

    CAMERA_POSITION = (-0.75, -0.3, 0.45)

    @classmethod
    def aim(cls, camera: Any, distance: float = 1.0) -> None:
        """Point ``camera`` (viser's ``initial_camera``, or a client's camera) at the
        vehicle from ``distance`` times the usual distance."""
        camera.position = tuple(distance * c for c in cls.CAMERA_POSITION)
        camera.look_at = (0.0, 0.0, 0.0)

    def __init__(self, scene: Any, frame: str) -> None:
        self._lock = threading.Lock()
        self.messages = 0  # property updates sent since built (module docstring)
        scene.set_up_direction("+z")
        # The ground as plain lines: viser's shaded grid costs a software-WebGL
        # browser nearly all its time (measured: 98 % of the main thread against 14 %).
        ticks = np.linspace(-1.0, 1.0, 9)
        lines = [[(k, -1.0, GROUND_Z), (k, 1.0, GROUND_Z)] for k in ticks]
        lines += [[(-1.0, k, GROUND_Z), (1.0, k, GROUND_Z)] for k in ticks]
        scene.add_line_segments("/ground", np.array(lines), colors=(190, 190, 195),
                                thickness=1.0, thickness_units="screen")
        scene.add_label("/ground/north", "N", position=(1.0, 0.0, 0.0))
        scene.add_label("/ground/west", "W", position=(0.0, 1.0, 0.0))
        self.vehicle = scene.add_frame("/vehicle", show_axes=False)
        flat = {"cast_shadow": False, "receive_shadow": False}  # cheap on software WebGL
        self._parts: list[tuple[Any, tuple[int, int, int]]] = []
        body = scene.add_box("/vehicle/body", color=(70, 70, 80),
                             dimensions=(0.09, 0.09, 0.04), **flat)
        nose = scene.add_box("/vehicle/nose", color=(255, 140, 0),
                             dimensions=(0.08, 0.025, 0.02), position=(0.085, 0.0, 0.0), **flat)
        self._parts += [(body, (70, 70, 80)), (nose, (255, 140, 0))]
        self.rotors = []
        # Motor positions in FLU: FRD (x, y) -> (x, -y).
        for m, (x, y) in enumerate(geometry(frame).motor_xy, start=1):
            px, py = ARM_LENGTH_M * x, -ARM_LENGTH_M * y
            heading = math.atan2(py, px)
            arm = scene.add_box(f"/vehicle/arm{m}", color=(90, 90, 100),
                                dimensions=(ARM_LENGTH_M, 0.018, 0.014),
                                position=(px / 2, py / 2, 0.0),
                                wxyz=(math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)),
                                **flat)
            self._parts.append((arm, (90, 90, 100)))
            self.rotors.append(scene.add_cylinder(
                f"/vehicle/rotor{m}", radius=0.07, height=0.012, color=MOTOR_UNKNOWN_RGB,
                position=(px, py, 0.02), **flat))
            scene.add_label(f"/vehicle/rotor{m}/label", str(m), position=(0.0, 0.0, 0.03))
        self.status = scene.add_label("/status", "", position=(0.0, 0.0, 0.16),
                                      anchor="bottom-center", font_screen_scale=1.4,
                                      visible=False)
        self.rotor_rgb: list[tuple[int, int, int] | None] = [None] * len(self.rotors)
        self.frozen_text: str | None = None
        self.wxyz: np.ndarray | None = None  # the orientation last sent
        self.source: Any = None  # whose snapshots it draws (``follow``; None: any)

    def follow(self, source: Any) -> None:
        """Draw ``source``'s snapshots from now on (the tab turned to another vehicle):
        a push of another's still in flight is dropped."""
        with self._lock:
            self.source = source

    def show(self, snap: Any, frozen_text: str | None, source: Any = None) -> None:
        """The view of one snapshot (of ``source``: dropped unless it is the one followed);
        ``frozen_text`` marks it as not live. Sends only what changed since the last push."""
        wxyz = attitude_wxyz(snap.attitude_rad)
        failed = failed_motors(snap.events)
        motors = snap.motors_us or (None,) * len(self.rotors)
        with self._lock:
            if source is not self.source:
                return  # a vehicle the tab has turned from
            if self.wxyz is None or turned_rad(wxyz, self.wxyz) > ATTITUDE_STEP_RAD:
                self.vehicle.wxyz = self.wxyz = wxyz
                self.messages += 1
            for i, rotor in enumerate(self.rotors):
                rgb = (FROZEN_RGB if frozen_text is not None and (i + 1) not in failed
                       else motor_color(motors[i], failed=(i + 1) in failed))
                if rgb != self.rotor_rgb[i]:
                    rotor.color = rgb
                    self.rotor_rgb[i] = rgb
                    self.messages += 1
            self._mark(frozen_text)

    def mark(self, frozen_text: str | None) -> None:
        """Grey, see-through and labelled while ``frozen_text``; as built otherwise."""
        with self._lock:
            self._mark(frozen_text)

    def _mark(self, frozen_text: str | None) -> None:
        was = self.frozen_text
        self.frozen_text = frozen_text
        if (was is None) != (frozen_text is None):
            opacity = None if frozen_text is None else FROZEN_OPACITY
            for part, color in self._parts:
                part.color = color if frozen_text is None else FROZEN_RGB
                part.opacity = opacity
            for rotor in self.rotors:
                rotor.opacity = opacity
            self.status.visible = frozen_text is not None
            self.messages += 2 * len(self._parts) + len(self.rotors) + 1
        if frozen_text is not None and frozen_text != was:
            self.status.text = frozen_text
            self.messages += 1
