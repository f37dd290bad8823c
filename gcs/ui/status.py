"""The status strip: what state the link, the vehicle and the station are in, always
at the top of the control panel, and a banner when what is shown is not live.

The link in one word, by the link's own rule (one rule for the strip, REST
``/api/health`` and the recording):

- ``waiting``: no vehicle heartbeat yet;
- ``lost``: no vehicle heartbeat for the link's timeout (3 s: ``LinkHealth.connected``
  is False);
- ``degraded``: heartbeats arrive, but the link names a problem (``LinkHealth.problems``,
  ``gcs.telemetry.link``: IMU below 80 % of nominal, more than 5 % lost over the last
  5 s, signing trouble, a second sender with the vehicle's id);
- ``up``: otherwise.

The strip shows the loss over the last ``LOSS_WINDOW_S`` (counted from the link's
sequence numbers, so a bad minute long ago does not colour today's figure).

The strip's indicators: link (with IMU rate and recent loss), vehicle armed and
mode, its reboot (once one is seen: ``REBOOTED 14:03:27 · RE-READING`` in red while
what it holds is unknown, then amber for a minute, then grey), excitation
(EXC_ENABLE), adaptive mode (FTR_ADAPT), the fault this station injected (which
motor), the model this station pushed (``PLAN <id>``, amber ``REPLACED`` once
something replaced it), the change alarms (active, not yet acknowledged), signing,
recording (green while written; amber ``DISK LOW`` when the disk is under the
station's threshold or minutes from full; red ``NOT RECORDING: disk full (0.0 MB
free)`` when the disk refuses it, ``gcs.server.recording``), and the vehicle time
with the attitude in degrees. A value the station does not know (none read yet, or
not since a reboot) shows ``?``. Under them, the notices of the last ``NOTICE_SHOW_S``
(the link lost or restored, its serial device reopened, the recording stopped or
resumed), each with its time.

The banner, and what greys: with the link lost, or no telemetry sample for 0.5 s
(``Snapshot.stale``), the banner says so with its age (``LINK LOST 4.2 s``) and, on a
serial link whose device is gone, which device and that the station looks for it;
the estimates (plots and readouts) grey out; the 3D view marks itself (``gcs.ui.scene``).
When the session stops publishing, the banner says the station is not updating; when
the station stops, the page says ``STATION STOPPED``. With the link fine and the
recording stopped, an amber banner says ``NOT RECORDING``. Should the page stop hearing
from the station at all (the station killed, the network gone), a watchdog in the
strip's own HTML (a CSS animation restarted by every update) covers it after
``WATCHDOG_S`` with "no update from the station": a page never keeps saying "link
up" on its own.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

from gcs.storage import size_text
from gcs.ui import format as fmt
from gcs.ui.alarms import alarm_counts

IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
"""The messages whose rate is the IMU rate (the fastest of them), as the link counts it."""
WATCHDOG_S = 2.5
"""Without an update for this long, the page covers the strip with a warning."""
LOSS_WINDOW_S = 5.0
"""The window of the loss figure the strip shows."""
SNAPSHOT_LATE_S = 1.5
"""A session snapshot older than this: the station is not updating."""
NOTICE_SHOW_S = 30.0
"""A notice stays on the strip this long."""
NOTICES_SHOWN = 3

_GREY_ESTIMATES = (".uplot-container{opacity:0.45;filter:grayscale(1)}"
                   ".gcs-readout{opacity:0.5;filter:grayscale(1)}")


@dataclass(frozen=True)
class LinkState:
    """The link in one word (``waiting``, ``up``, ``degraded``, ``lost``), why, and
    the figures behind it."""

    word: str
    level: str
    imu_hz: float
    recent_loss_percent: float | None
    age_s: float | None
    reasons: tuple[str, ...] = ()

    @property
    def live(self) -> bool:
        return self.word in ("up", "degraded")


class LinkAssessor:
    """The link's word for successive snapshots, with the loss over the last
    ``LOSS_WINDOW_S`` of its packet counters (module docstring)."""

    def __init__(self) -> None:
        self._counts: deque[tuple[float, int, int]] = deque()

    def assess(self, link: Any, now_s: float) -> LinkState:
        lost, received = int(link.lost_packets), int(link.messages_received)
        counts = self._counts
        if counts and (now_s < counts[-1][0] or received < counts[-1][2]):
            counts.clear()  # a new link, or a clock that went back
        counts.append((now_s, lost, received))
        while len(counts) > 2 and counts[1][0] <= now_s - LOSS_WINDOW_S:
            counts.popleft()
        recent = None
        t0, lost0, received0 = counts[0]
        if now_s - t0 >= 0.5:
            d_lost, d_received = lost - lost0, received - received0
            if d_lost + d_received > 0:
                recent = 100.0 * d_lost / (d_lost + d_received)
        imu = max((float(link.rates_hz.get(k, 0.0)) for k in IMU_TYPES), default=0.0)
        age = link.message_age_s if link.message_age_s is not None else link.heartbeat_age_s
        if link.heartbeat_age_s is None:
            return LinkState("waiting", "off", imu, recent, age, ("no vehicle heartbeat yet",))
        if not link.connected:
            device = getattr(link, "device_problem", None)
            return LinkState("lost", "alarm", imu, recent, age,
                             (f"no heartbeat for {fmt.duration(link.heartbeat_age_s)}",
                              *((device,) if device else ())))
        problems = tuple(str(p) for p in (getattr(link, "problems", ()) or ()))
        if problems:
            return LinkState("degraded", "warn", imu, recent, age, problems)
        return LinkState("up", "ok", imu, recent, age)


@dataclass(frozen=True)
class Banner:
    level: str
    text: str


@dataclass(frozen=True)
class StatusView:
    """What the strip shows for one snapshot: its indicators (HTML), the banner, and
    whether the estimates are to be greyed (not live)."""

    html: str
    banner: Banner | None
    frozen: bool
    link: LinkState | None


def _flag(value: bool | None, on: str = "ON", off: str = "OFF") -> tuple[str, str]:
    if value is None:
        return "?", "off"
    return (on, "info") if value else (off, "off")


def signing_chip(link: Any) -> tuple[str, str, str]:
    """(text, level, tooltip) of the signing indicator: the link's ``signing`` words
    when it has them (``on`` green, ``off`` grey: no key configured, anything else red:
    ``wrong key``, ``vehicle unsigned``, ``no key: the vehicle signs``), else what its
    counters show."""
    words = getattr(link, "signing", None)
    rejected = int(getattr(link, "signature_rejected", 0) or 0)
    tip = f"{rejected} unsigned or badly signed packets refused" if rejected else ""
    if isinstance(words, str) and words.strip():
        w = words.strip()
        low = w.lower()
        if low in ("on", "signed"):
            level = "ok"
        elif low in ("off", "disabled"):
            level = "off"
        else:
            level = "alarm"
        return w.upper(), level, tip or f"MAVLink signing: {w}"
    if rejected:
        return f"REJECTING ({rejected})", "warn", tip
    return "n/a", "off", "the link does not say whether it is signed"


def _banner(snap: Any, link: LinkState, now_s: float) -> Banner | None:
    late = now_s - snap.wall_time_s
    if late > SNAPSHOT_LATE_S:
        return Banner("alarm", f"STATION NOT UPDATING for {fmt.duration(late)}: "
                               "everything shown is old")
    t = fmt.vehicle_time(snap.vehicle_time_s)
    if link.word == "lost":
        device = "".join(f"; {r}" for r in link.reasons[1:])
        return Banner("alarm", f"LINK LOST {fmt.duration(link.age_s)}: no heartbeat{device}; "
                               f"estimates and the 3D view show the last data (t = {t})")
    if link.word == "waiting":
        return Banner("off", "WAITING FOR THE VEHICLE: no heartbeat yet")
    if snap.stale:
        return Banner("alarm", f"NO TELEMETRY {fmt.duration(snap.sample_age_s)}: "
                               f"estimates stale, the 3D view frozen (t = {t})")
    reboot = getattr(snap.vehicle, "reboot", None)
    if reboot is not None and reboot.rereading:
        return Banner("warn", f"VEHICLE REBOOTED at {fmt.wall_clock(reboot.wall_time_s)}: "
                              "re-reading its parameters; its excitation, adaptive mode, "
                              "flown model and faults are unknown until then")
    if link.word == "degraded":
        return Banner("warn", "LINK DEGRADED: " + "; ".join(link.reasons))
    recording = getattr(snap, "recording_status", None)
    if recording is not None and not recording.recording:
        return Banner("warn", f"NOT RECORDING: {recording.reason} "
                              f"({size_text(recording.free_bytes)} free) since "
                              f"{fmt.wall_clock(recording.since_wall_s)}: the flight goes on; "
                              "telemetry and estimates are not saved until the disk takes "
                              "them again")
    return None


def actuator_chip(ident: Any) -> str | None:
    """The ACTUATOR indicator: the motors' lag and delay the station's estimator
    compensates (ms) and where they came from: ``62 ±5 · 14 ±3`` green when identified
    from the data (±2σ), ``GIVEN`` when configured, ``ASSUMED`` (blue) when a default
    stands because nobody gave one and the data have not determined the vehicle's own.
    None before the station estimates."""
    compensated = getattr(ident, "compensated", None)
    if not compensated:
        return None
    lag, delay = 1e3 * compensated["lag_s"], 1e3 * compensated["delay_s"]
    origins = {compensated.get("lag_from"), compensated.get("delay_from")}
    mode = getattr(ident, "mode", "identify")
    if origins == {"identified"}:
        text = (f"{lag:.0f} ±{2e3 * (compensated.get('lag_sd_s') or 0):.0f} · "
                f"{delay:.0f} ±{2e3 * (compensated.get('delay_sd_s') or 0):.0f} ms")
        return fmt.chip("ACTUATOR", text, "ok", "the motors' lag · delay identified from "
                        "the data (±2σ), compensated by the station's estimator")
    plain = f"{lag:.0f} · {delay:.0f} ms"
    if "default" not in origins:
        return fmt.chip("ACTUATOR", f"GIVEN {plain}", "ok",
                        "the motors' lag · delay as configured"
                        + (" (fixed: not identified)" if mode == "fixed" else ""))
    latest = getattr(ident, "latest", None) or {}
    found = latest.get("actuator") if latest else None
    if mode == "fixed":
        tip = "fixed: the station's default, not identified (give motor_lag_s, motor_delay_s)"
    elif found and not latest.get("actuator_identified"):
        tip = (f"the station's default: the data do not determine the vehicle's own yet "
               f"(lag ±{2e3 * (found.get('lag_sd_s') or 0):.0f} ms, delay "
               f"±{2e3 * (found.get('delay_sd_s') or 0):.0f} ms at 2σ)")
    else:
        tip = "the station's default until the data determine the vehicle's own"
    return fmt.chip("ACTUATOR", f"ASSUMED {plain}", "info", tip)


def rec_chip(snap: Any) -> str:
    """The REC indicator: the folder's name while written, ``DISK LOW`` when the disk is
    low, ``NOT RECORDING`` with the reason and the free space when it is not written."""
    recording = getattr(snap, "recording_status", None)
    if not snap.recording:
        return fmt.chip("REC", "NOT RECORDED", "warn")
    name = PurePath(snap.recording).name
    if recording is None:
        return fmt.chip("REC", name, "ok", snap.recording)
    if not recording.recording:
        return fmt.chip("REC", f"NOT RECORDING: {recording.reason} "
                               f"({size_text(recording.free_bytes)} free)", "alarm",
                        f"{recording.text}; {recording.error}")
    if recording.warning:
        return fmt.chip("REC", f"{name} · DISK LOW {size_text(recording.free_bytes)}", "warn",
                        recording.warning)
    return fmt.chip("REC", name, "ok", f"{snap.recording}: {recording.text}")


def notices_html(snap: Any) -> str:
    """The notices of the last ``NOTICE_SHOW_S``, newest last (empty: none)."""
    recent = [n for n in getattr(snap, "notices", ())
              if 0.0 <= snap.wall_time_s - n.wall_time_s <= NOTICE_SHOW_S][-NOTICES_SHOWN:]
    return "".join(
        f'<div class="gcs-notice gcs-{n.level}" style="font-size:0.8em;'
        f'color:{fmt.LEVEL_COLORS[n.level]}">{fmt.esc(fmt.wall_clock(n.wall_time_s))} '
        f"{fmt.esc(n.text)}</div>" for n in recent)


def not_live(snap: Any, link: LinkState, now_s: float) -> str | None:
    """What the 3D view's label says when it is not live (None: live):
    ``STATION NOT UPDATING``, ``LINK LOST 4.2 s``, ``WAITING FOR THE VEHICLE``,
    ``NO TELEMETRY 0.8 s``."""
    if now_s - snap.wall_time_s > SNAPSHOT_LATE_S:
        return "STATION NOT UPDATING"
    if link.word == "lost":
        return f"LINK LOST {fmt.duration(link.age_s)}"
    if link.word == "waiting":
        return "WAITING FOR THE VEHICLE"
    if snap.stale:
        return f"NO TELEMETRY {fmt.duration(snap.sample_age_s)}"
    return None


_SEQ = itertools.count(1)


def status_view(snap: Any | None, link: LinkState | None, now_s: float) -> StatusView:
    """The strip for ``snap`` (None: nothing from the session yet)."""
    seq = next(_SEQ)
    if snap is None or link is None:
        banner = Banner("off", "WAITING FOR THE STATION: no snapshot yet")
        return StatusView(_strip(seq, None, [], banner, True), banner, True, link)
    vehicle = snap.vehicle
    chips = []
    if link.word == "up":
        loss = link.recent_loss_percent if link.recent_loss_percent is not None \
            else snap.link.loss_percent
        chips.append(fmt.chip("LINK", f"UP {link.imu_hz:.0f} Hz · {loss:.1f} % lost", "ok",
                              snap.link.describe()))
    elif link.word == "degraded":
        chips.append(fmt.chip("LINK", f"DEGRADED {link.imu_hz:.0f} Hz", "warn",
                              "; ".join(link.reasons)))
    elif link.word == "lost":
        chips.append(fmt.chip("LINK", f"LOST {fmt.duration(link.age_s)}", "alarm",
                              snap.link.describe()))
    else:
        chips.append(fmt.chip("LINK", "WAITING", "off", snap.link.describe()))
    if vehicle.armed is None:
        chips.append(fmt.chip("VEHICLE", "?" if vehicle.mode is None else vehicle.mode, "off"))
    else:
        armed = "ARMED" if vehicle.armed else "DISARMED"
        mode = f" · {vehicle.mode}" if vehicle.mode else ""
        chips.append(fmt.chip("VEHICLE", armed + mode, "warn" if vehicle.armed else "off"))
    reboot = getattr(vehicle, "reboot", None)
    if reboot is not None:
        chips.append(_reboot_chip(reboot, snap.wall_time_s))
    autopilot = getattr(vehicle, "autopilot", None)
    if autopilot not in (None, "contract"):  # a third-party autopilot: what it is, its frame
        version = (getattr(vehicle, "version", None) or {}).get("flight_sw")
        frame = getattr(vehicle, "frame", None)
        text = " ".join(filter(None, ((vehicle.autopilot_name or autopilot).upper(), version)))
        text += f" · {frame.upper()}" if frame else " · FRAME UNKNOWN"
        chips.append(fmt.chip("AUTOPILOT", text, "off" if frame else "alarm",
                              vehicle.frame_source))
    text, level = _flag(vehicle.excitation)
    chips.append(fmt.chip("EXCITATION", text, level, "EXC_ENABLE"))
    text, level = _flag(vehicle.adaptive)
    chips.append(fmt.chip("ADAPTIVE", text, "warn" if vehicle.adaptive else level,
                          "FTR_ADAPT: onboard estimates drive the NDI"))
    faults = tuple(vehicle.injected_faults)
    if faults:
        chips.append(fmt.chip("FAULT", "MOTOR " + ", ".join(map(str, faults)) + " CUT",
                              "alarm", "injected by this station, not cleared"))
    else:
        chips.append(fmt.chip("FAULT", "none", "ok" if vehicle.failure_injection is not None
                              else "off"))
    pushed = getattr(vehicle, "model", None)
    if pushed is not None:
        if pushed.state == "flown":
            chips.append(fmt.chip("MODEL", f"PLAN {pushed.plan}", "ok",
                                  f"pushed by {pushed.who} at "
                                  f"{fmt.wall_clock(pushed.pushed_wall_s)}"))
        else:
            chips.append(fmt.chip("MODEL", f"PLAN {pushed.plan} REPLACED", "warn",
                                  f"pushed by {pushed.who}, replaced by {pushed.replaced_by} "
                                  f"at {fmt.wall_clock(pushed.replaced_wall_s)}"))
    force, new, recovered = alarm_counts(snap.events)
    if new:
        chips.append(fmt.chip("ALARMS", f"{force} ACTIVE · {new} NEW", "alarm",
                              "change alarms in force; NEW: not acknowledged yet"))
    elif force:
        chips.append(fmt.chip("ALARMS", f"{force} ACKNOWLEDGED", "warn",
                              "change alarms in force, every one acknowledged"))
    else:
        chips.append(fmt.chip("ALARMS", "none" + (f" · {recovered} RECOVERED" if recovered
                                                  else ""), "ok",
                              "no change alarm in force" + (
                                  "; recoveries are information" if recovered else "")))
    actuator = actuator_chip(getattr(snap, "identification", None))
    if actuator is not None:
        chips.append(actuator)
    text, level, tip = signing_chip(snap.link)
    chips.append(fmt.chip("SIGNING", text, level, tip))
    chips.append(rec_chip(snap))
    banner = _banner(snap, link, now_s)
    frozen = banner is not None and banner.level == "alarm"
    return StatusView(_strip(seq, snap, chips, banner, frozen), banner, frozen, link)


REBOOT_WARN_S = 60.0
"""After the re-read, the reboot chip stays amber this long, then turns grey."""


def _reboot_chip(reboot: Any, now_s: float) -> str:
    """The reboot indicator (module docstring), its evidence in the tooltip."""
    at = fmt.wall_clock(reboot.wall_time_s)
    tip = reboot.evidence
    if reboot.lost:
        tip += "; lost with it: " + "; ".join(reboot.lost)
    if reboot.rereading:
        return fmt.chip("REBOOT", f"REBOOTED {at} · RE-READING", "alarm", tip)
    recent = reboot.reread_wall_s is not None and now_s - reboot.reread_wall_s <= REBOOT_WARN_S
    if reboot.changed:
        tip += "; now differs: " + ", ".join(reboot.changed)
    return fmt.chip("REBOOT", f"REBOOTED {at}", "warn" if recent else "off", tip)


def _strip(seq: int, snap: Any | None, chips: list[str], banner: Banner | None,
           frozen: bool) -> str:
    t = None if snap is None else snap.vehicle_time_s
    data_t = f"{t:.3f}" if t is not None and math.isfinite(t) else ""
    parts = [f'<div class="gcs-strip" data-seq="{seq}" data-t="{data_t}" '
             'style="position:relative;font-size:0.92em">',
             "<style>@keyframes gcs-watchdog{to{visibility:visible}}"
             + (_GREY_ESTIMATES if frozen else "") + "</style>"]
    if banner is not None:
        color = fmt.LEVEL_COLORS[banner.level]
        parts.append(f'<div class="gcs-banner gcs-{banner.level}" style="background:{color};'
                     'color:white;font-weight:700;padding:4px 6px;margin-bottom:4px;'
                     f'border-radius:4px">{fmt.esc(banner.text)}</div>')
    parts.append("".join(chips))
    if snap is not None:
        parts.append(notices_html(snap))
        parts.append('<div style="font-size:0.85em;color:#343a40">'
                     f"t {fmt.esc(fmt.vehicle_time(snap.vehicle_time_s))} · "
                     f"{fmt.esc(fmt.attitude(snap.attitude_rad))} · {snap.samples} samples"
                     "</div>")
    # The watchdog: hidden now, shown if this HTML is not replaced within WATCHDOG_S.
    parts.append('<div class="gcs-watchdog" style="visibility:hidden;position:absolute;'
                 'inset:0;background:rgba(73,80,87,0.93);color:white;font-weight:700;'
                 'display:flex;align-items:center;justify-content:center;text-align:center;'
                 f'animation:gcs-watchdog 0s linear {WATCHDOG_S}s forwards;border-radius:4px">'
                 "NO UPDATE FROM THE STATION: what this page shows is old</div>")
    parts.append("</div>")
    return "".join(parts)


def stopped_html() -> str:
    """The strip's last words when the station stops."""
    return ('<div class="gcs-strip" data-seq="stopped"><style>' + _GREY_ESTIMATES
            + '</style><div class="gcs-banner gcs-off" style="background:#495057;color:white;'
            'font-weight:700;padding:6px;border-radius:4px">STATION STOPPED: this page no '
            "longer updates; the link, vehicle and estimates shown are not live</div></div>")


class StatusPanel:
    """One browser tab's strip (an HTML element at the top of the control panel)."""

    def __init__(self, gui: Any, order: float = 0.0) -> None:
        self.html = gui.add_html(status_view(None, None, 0.0).html, order=order)
        self._shown: str | None = None

    def show(self, html: str) -> None:
        if html != self._shown:
            self.html.content = html
            self._shown = html

    @property
    def content(self) -> str:
        return self.html.content
