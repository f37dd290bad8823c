"""The operator's dashboard (viser), as panels each fed the same ``Snapshot``:
``status`` (strip and banners), ``controls`` (token gate, toggles, hold-to-confirm),
``alarms``, ``plots``, ``scene`` (3D view), ``export``; ``format`` holds the words and
numbers they share and ``dashboard`` assembles them (``Dashboard``)."""
