"""The fleet strip: every vehicle the station serves at a glance, and those waiting for an
operator to accept them (docs/architecture.md §6, several vehicles).

One tile per served vehicle, from the roster's status (``gcs.server.roster.vehicle_status``,
the same words as ``GET /api/vehicles``): its system id and name, its link (``up`` /
``degraded`` / ``lost``), the session's health, how many axes' verdicts are usable; the
tile of the vehicle the tab looks at is outlined and says so. A waiting vehicle gets a
grey tile, "waiting for acceptance", with what it says it is: it has no session and no
action until an operator accepts it (REST ``POST /api/vehicles/{sysid}/accept``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gcs.ui import format as fmt

LINK_LEVELS = {"up": "ok", "degraded": "warn", "lost": "alarm"}
HEALTH_LEVELS = {"ok": "ok", "degraded": "warn", "lost": "alarm"}


def _tile(level: str, body: str, watched: bool, sysid: int) -> str:
    border = "3px solid #212529" if watched else f"1px solid {fmt.LEVEL_COLORS[level]}"
    return (f'<div class="gcs-fleet-tile gcs-fleet-{level}" data-sysid="{sysid}" '
            f'style="border:{border};background:{fmt.LEVEL_BACKGROUNDS[level]};'
            'border-radius:4px;padding:2px 6px;margin:2px;font-size:0.75em;'
            f'line-height:1.3;min-width:7em">{body}</div>')


def fleet_html(vehicles: Sequence[dict[str, Any]], waiting: Sequence[dict[str, Any]],
               watched_sysid: int | None) -> str:
    """The strip: a tile per served vehicle (``vehicles``: ``vehicle_status`` documents),
    then one per waiting vehicle (``Roster.waiting``'s); ``watched_sysid`` is outlined."""
    tiles = []
    for v in vehicles:
        link = str(v.get("link") or "lost")
        health = str(v.get("health") or "lost")
        level = HEALTH_LEVELS.get(health, "warn")
        name = f" {fmt.esc(v['name'])}" if v.get("name") else ""
        watched = v.get("sysid") == watched_sysid
        body = (f"<b>{v.get('sysid')}{name}</b>{' · shown' if watched else ''}<br>"
                f'link <b style="color:{fmt.LEVEL_COLORS[LINK_LEVELS.get(link, "warn")]}">'
                f"{fmt.esc(link)}</b> · {fmt.esc(health)}<br>"
                f"usable {fmt.esc(v.get('usable_axes') or '?')}")
        tiles.append(_tile(level, body, watched, int(v.get("sysid") or 0)))
    for w in waiting:
        says = w.get("says") or {}
        named = f" '{fmt.esc(says['name'])}'" if says.get("name") else ""
        body = (f"<b>{w.get('sysid')}{named}</b><br>waiting for acceptance<br>"
                f"{fmt.esc(says.get('type') or 'no heartbeat yet')}")
        tiles.append(_tile("off", body, False, int(w.get("sysid") or 0)))
    return ('<div class="gcs-fleet" style="display:flex;flex-wrap:wrap">'
            + "".join(tiles) + "</div>")
