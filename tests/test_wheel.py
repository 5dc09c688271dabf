"""prepush installed from its wheel works outside the checkout.

A user gets the wheel (``pip install prepush``), not this folder: the built-in scenarios
and the web pages must be package data found through ``importlib.resources``, not files
beside the source. Installed from a checkout-relative layout, ``prepush plan t-shape`` in
another folder said *no scenario file or built-in named 't-shape' (built-ins: )* and
``prepush serve`` failed at startup.

The wheel is built (``pip wheel``, the project's own setuptools backend) from a copy of the
source, so the checkout gets no ``build/``, and installed with ``pip --no-deps
--no-index`` into a fresh venv without pip. Its dependencies are the test venv's, put on
the fresh venv's path by a ``.pth`` line: a path line adds the folder but runs none of its
``.pth`` files, so the checkout's editable install stays out, and ``pip check`` still
judges the wheel's requirements against them. No network, a few seconds instead of the
minute that installing numpy, scipy, MuJoCo and Dask again would take. Every command runs
in a temporary folder, and the test checks that the code it ran came from the venv.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import httpx
import pytest
from conftest import QUICK, serve_process, wait_for_batch

pytestmark = [pytest.mark.wheel, pytest.mark.timeout(300)]

ROOT = Path(__file__).resolve().parent.parent
NOT_SOURCE = (
    ".git",
    ".venv",
    "build",
    "dist",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    "test-artifacts",
    "prepush.db*",
)
PACKAGE_DATA = ("planner/assets", "server/web")
"""Folders whose every file must ship in the wheel."""


def run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 120):
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{cmd}: exit {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


def user_env() -> dict[str, str]:
    """The environment, less what would point the installed prepush back at the checkout."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PREPUSH_ASSETS")}
    return {**env, "PYTHONNOUSERSITE": "1"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    source = tmp_path_factory.mktemp("source") / "prepush"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    out = tmp_path_factory.mktemp("dist")
    pip = [sys.executable, "-m", "pip"]
    run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), "."],
        cwd=source,
        env=user_env(),
    )
    (built,) = out.glob("prepush-*.whl")
    return built


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed; the test venv's packages as its dependencies."""
    where = tmp_path_factory.mktemp("venv") / "v"
    env = user_env()
    run([sys.executable, "-m", "venv", "--without-pip", str(where)], cwd=where.parent, env=env)
    python = where / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(python)]
    run([*pip, "install", "--no-deps", "--no-index", "-q", str(wheel)], cwd=where.parent, env=env)
    purelib = run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        cwd=where.parent,
        env=env,
    ).stdout.strip()
    (Path(purelib) / "_prepush_test_dependencies.pth").write_text(
        sysconfig.get_path("purelib") + "\n"
    )
    run([*pip, "check"], cwd=where.parent, env=env)
    return where


@pytest.fixture
def elsewhere(tmp_path) -> Path:
    """A working folder outside the checkout."""
    assert ROOT not in tmp_path.parents
    return tmp_path


def test_the_wheel_carries_every_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = [
        p.relative_to(ROOT).as_posix()
        for folder in PACKAGE_DATA
        for p in sorted((ROOT / folder).rglob("*"))
        if p.is_file() and "__pycache__" not in p.parts
    ]
    assert any(name.endswith("t-shape.json") for name in shipped)  # the folders are there
    missing = [name for name in shipped if name not in names]
    assert not missing, f"not in {wheel.name}: {missing}"


def test_installed_code_runs_from_the_venv(venv, elsewhere):
    code = (
        "import planner, server, planner.cli, importlib.metadata as m\n"
        "print(planner.__file__); print(server.__file__); print(m.version('prepush'))"
    )
    out = run([str(venv / "bin" / "python"), "-c", code], cwd=elsewhere, env=user_env())
    planner_file, server_file, version = out.stdout.split()
    for file in (planner_file, server_file):
        assert Path(file).resolve().is_relative_to(venv.resolve()), file
    prepush = str(venv / "bin" / "prepush")
    shown = run([prepush, "--version"], cwd=elsewhere, env=user_env()).stdout.strip()
    assert shown == f"prepush {version}"


def test_plan_and_verify_a_built_in(venv, elsewhere):
    prepush = str(venv / "bin" / "prepush")
    env = user_env()
    out = run([prepush, "plan", "t-shape", "--quiet", "--out", "plan.json"], elsewhere, env)
    assert "plan written to plan.json" in out.stdout
    assert (elsewhere / "plan.json").is_file()
    out = run([prepush, "verify", "plan.json"], elsewhere, env, timeout=240)
    assert out.stdout.strip().endswith("PASSED"), out.stdout


def test_serve_the_api_the_pages_and_the_scene(venv, elsewhere):
    server = serve_process(
        elsewhere / "jobs.db",
        scene=True,
        env={**user_env(), "PREPUSH_SCENE_ENVMAP": "0", "PREPUSH_WORKERS": "1"},
        command=[str(venv / "bin" / "prepush")],
        cwd=elsewhere,
    )
    try:
        with httpx.Client(base_url=server.url, timeout=60) as client:
            listed = client.get("/api/scenarios").json()["scenarios"]
            shipped = sorted(p.stem for p in (ROOT / "planner/assets/scenarios").glob("*.json"))
            assert [s["name"] for s in listed] == shipped
            page = client.get("/")
            assert page.status_code == 200
            assert "<title>prepush — stable prehensile pushing</title>" in page.text
            scene = client.get("/scene/")
            assert scene.status_code == 200
            assert "a scene field's typed text is committed on Enter" in scene.text
            docs = client.get("/docs")
            assert docs.status_code == 200 and "swagger" in docs.text.lower()
            r = client.post("/api/batches", json={"scenario": QUICK, "items": [{}]})
            assert r.status_code == 202, r.text
            batch = wait_for_batch(client, r.json()["id"], timeout=120)
            assert batch["summary"]["all_finished"]
            assert [(i["status"], i["found"]) for i in batch["items"]] == [("done", True)]
            page = client.get(f"/batches/{batch['id']}")
            assert page.status_code == 200 and "<title>prepush — batch</title>" in page.text
    finally:
        log = server.log()
        server.stop()
    assert "Application startup failed" not in log
