"""Page-wide fixes of viser 1.1's page, sent once as the first HTML element of the
control panel (pure: strings only).

- ``HIDE_VISER_MENU_CSS``: viser's "configuration & diagnostics" menu (server URL,
  dev settings, scene tree) has no switch in viser 1.1: its header button is hidden.
- ``STICKY_STRIP_CSS``: the status strip stays at the top of the control panel while
  the panel scrolls (to reach Confirm, the alarms, the export), so the link, FAULT and
  ALARMS are never off screen. The strip's box is made ``position: sticky`` within the
  panel's scrolling viewport (Mantine's ``ScrollArea``), and the boxes between them
  let it overflow (a box with ``overflow: hidden`` would be the sticky's container
  instead, and the strip would scroll away with it).
- ``LABEL_FOR_SCRIPT``: viser's labelled inputs render ``<label for=UUID>`` but its text
  input does not give its ``<input>`` that id, so a click on "Operator token" does not
  focus the field and assistive tools cannot name it. A small script (run by an
  image's ``onerror``: viser inserts HTML with ``innerHTML``, which runs no ``<script>``)
  gives each such input the id its label names, again whenever viser re-renders
  (a ``MutationObserver``).
"""

from __future__ import annotations

HIDE_VISER_MENU_CSS = (
    "button:has(svg.tabler-icon-adjustments),"
    "button:has(svg.tabler-icon-arrow-back){display:none!important}")
"""Hides viser's "configuration & diagnostics" toggle (a tabler "adjustments" icon)."""

_STRIP_BOX = "div:has(> .gcs-strip)"
STICKY_STRIP_CSS = (
    f"{_STRIP_BOX}{{position:sticky;top:0;z-index:20;background:var(--mantine-color-body,"
    "#fff);padding-top:2px;box-shadow:0 2px 3px -2px rgba(0,0,0,0.25)}"
    ".mantine-ScrollArea-content div:has(.gcs-strip){overflow:visible!important}"
    ".gcs-strip .gcs-chip{max-width:100%;overflow-wrap:anywhere}")
"""Keeps the strip on screen while the control panel scrolls (module docstring)."""

LABEL_FOR_SCRIPT = (
    "if(!window.__gcsLabelFor){window.__gcsLabelFor=1;const fix=()=>{"
    "document.querySelectorAll('label[for]').forEach(l=>{"
    "if(!l.htmlFor||document.getElementById(l.htmlFor))return;"
    "const row=l.closest('.mantine-Flex-root');"
    "const i=row&&row.querySelector('input:not([type=hidden]),textarea');"
    "if(i){i.id=l.htmlFor;}});};fix();"
    "new MutationObserver(fix).observe(document.body,{childList:true,subtree:true});}")
"""Gives each labelled input the id its label's ``for`` names (module docstring)."""

PAGE_HTML = (f"<style>{HIDE_VISER_MENU_CSS}{STICKY_STRIP_CSS}</style>"
             f'<img alt="" src="data:," style="display:none" onerror="{LABEL_FOR_SCRIPT}">')
"""The page-wide element: both styles and the label script."""
