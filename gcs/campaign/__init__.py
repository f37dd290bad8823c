"""The campaign: every flight of a folder listed, compared and trended in the browser
(``gcs campaign DIR``; the station serves its own sessions the same way under
``/campaign/``).

- ``engine``: the index and its work (the fleet's finder, a digest per log, the cache,
  the estimates on a Dask cluster in other processes, the progress);
- ``flights``: one flight as a worker makes it (the fleet's rows, what was flown, a
  short history);
- ``folder``: the campaign folder's own files (``DIR/.campaign/``: the cache by content);
- ``listing``: a flight as the page lists it, in words;
- ``views``, ``svg``: compare and trend, drawn as SVG here;
- ``pages``: a plain log's page (a session has its report, ``gcs.server.report``);
- ``upload``: a log from the browser, checked by content and stored;
- ``web``: the HTTP app, and its mount beside the station's REST API;
- ``command``: ``gcs campaign DIR``.

docs/architecture.md §6 describes the campaign among the station's surfaces.
"""
