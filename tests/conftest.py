"""How the suite shares two workers (``make test``: pytest-xdist, ``--dist loadgroup``,
``TEST_WORKERS=2``).

Each test file runs whole on one worker, so a module's fixture (a flight, a station, a
browser) is set up once; the files that drive Chromium (``pytest.mark.browser``) all go to
the same worker, one after another. Two browsers drawing WebGL in software at once on two
cores starve each other and everything beside them: a page then took over 20 s to show
its status strip. Run in one process (no ``-n``), the groups change nothing.
"""

from __future__ import annotations

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        group = "browser" if item.get_closest_marker("browser") else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(group))
