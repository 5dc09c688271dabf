"""The pages the server serves (landing page, batch page, the scene's input script).

They ship inside the package (``server/web/``, package data found through
:mod:`importlib.resources`), so an installed wheel serves them from any folder.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

WEB_DIR = Path(str(resources.files("server") / "web"))
"""``index.html``, ``batch.html``, ``scene_inputs.js`` (a real folder: the wheel installs
unzipped, and FastAPI's static files need one)."""
