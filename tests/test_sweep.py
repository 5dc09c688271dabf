"""Sweeps: the items a grid x goals x trials makes, the maps' numbers, ``prepush sweep``
(table, resume, Parquet, PNG, errors) and the same sweep through ``POST /api/batches``
(table, maps, page)."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import QUICK

from server.sweep import TABLE_COLUMNS, Sweep, maps, parse_range, plot_maps, table_row

PNG = b"\x89PNG\r\n\x1a\n"
BIN = Path(sys.executable).parent


def test_items_cross_goals_grid_and_trials():
    sweep = Sweep(
        grid={"pusher_friction": [0.2, 0.4], "grip_force": [5.0, 9.0, 15.0]},
        goals=[[0.01, 0, 0], [0.02, 0, 0]],
        trials=3,
        seed=7,
        common={"time_limit": 1.0},
    )
    items = sweep.items()
    assert sweep.size() == len(items) == 2 * 2 * 3 * 3
    assert items[0] == {
        "time_limit": 1.0,
        "pusher_friction": 0.2,
        "grip_force": 5.0,
        "goal": [0.01, 0.0, 0.0],
        "seed": 7,
    }
    assert [i["seed"] for i in items[:4]] == [7, 8, 9, 7]  # trials innermost, same seeds
    assert len({json.dumps(i, sort_keys=True) for i in items}) == len(items)
    # One trial keeps the scenario's (or the common) seed.
    assert "seed" not in Sweep(grid={"grip_force": [5.0]}).items()[0]


def test_parse_range():
    assert parse_range("pusher_friction=0.2:1.0:5") == (
        "pusher_friction",
        [0.2, 0.4, 0.6, 0.8, 1.0],
    )
    assert parse_range("grip_force=5,9") == ("grip_force", [5.0, 9.0])
    for bad in ("mass=1:2:3", "grip_force", "grip_force=1:2", "grip_force=a,b", "grip_force=nan"):
        with pytest.raises(ValueError, match="--grid"):
            parse_range(bad)


def _row(i, mu, grip, found, switches, t, status="done"):
    summary = {"found": found, "switch_overs": switches, "planning_time_s": t}
    return table_row(i, {"pusher_friction": mu, "grip_force": grip}, status, summary, None)


def test_maps_count_each_cell():
    rows = [
        _row(0, 0.2, 5.0, True, 2, 0.10),
        _row(1, 0.2, 5.0, False, 0, 0.50),
        _row(2, 0.2, 5.0, True, 4, 0.30),
        _row(3, 0.4, 5.0, True, 1, 0.20),
        _row(4, 0.2, 9.0, False, 0, 1.00),
        _row(5, 0.4, 9.0, None, None, None, status="running"),
    ]
    m = maps(rows)
    assert (m.x, m.y) == ("pusher_friction", "grip_force")
    assert m.x_values == [0.2, 0.4] and m.y_values == [5.0, 9.0]
    # cell [grip 5, mu 0.2]: 2 of 3 found, switch-overs of the found (2, 4), times of all
    assert m.success_rate[0, 0] == pytest.approx(2 / 3)
    assert m.median_switch_overs[0, 0] == 3.0
    assert m.median_planning_time_s[0, 0] == pytest.approx(0.30)
    assert m.success_rate[0, 1] == 1.0 and m.median_switch_overs[0, 1] == 1.0
    assert m.success_rate[1, 0] == 0.0 and np.isnan(m.median_switch_overs[1, 0])
    # a cell whose plan still runs: counted, not finished, no numbers yet
    assert m.plans[1, 1] == 1 and m.finished[1, 1] == 0 and np.isnan(m.success_rate[1, 1])
    swapped = maps(rows, x="grip_force", y="pusher_friction")
    assert np.array_equal(swapped.success_rate, m.success_rate.T, equal_nan=True)
    assert plot_maps(m, "test").startswith(PNG)
    with pytest.raises(ValueError, match="no axis"):
        maps(rows, x="mass")


def _sweep(*args: str, quiet: bool = True) -> subprocess.CompletedProcess:
    cmd = [str(BIN / "prepush"), "sweep", QUICK, "--workers", "1", *args]
    cmd += ["--quiet"] if quiet else []
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


SMALL = ("--grid", "pusher_friction=0.6,0.9", "--trials", "2", "--seed", "1")
SMALL += ("--time-limit", "20", "--max-iterations", "300")


def _read(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def test_sweep_cli_table_plot_json_and_resume(tmp_path):
    out, png = tmp_path / "t.csv", tmp_path / "maps.png"
    run = _sweep(*SMALL, "--out", str(out), "--plot", str(png), "--json")
    assert run.returncode == 0, run.stderr[-2000:]
    printed = json.loads(run.stdout)
    rows = _read(out)
    assert list(rows[0]) == list(TABLE_COLUMNS)
    assert [r["index"] for r in rows] == ["0", "1", "2", "3"]
    assert [(r["pusher_friction"], r["seed"]) for r in rows] == [
        ("0.6", "1"),
        ("0.6", "2"),
        ("0.9", "1"),
        ("0.9", "2"),
    ]
    assert all(r["status"] == "done" for r in rows)
    assert printed["summary"]["total"] == 4
    assert [r["seed"] for r in printed["rows"]] == [1, 2, 1, 2]
    assert png.read_bytes().startswith(PNG)

    # An interrupted sweep: two rows written, one of them cancelled. Resuming keeps the
    # finished row as it was (its timing too: not planned again) and plans the rest.
    header, first, second = out.read_text().splitlines()[:3]
    out.write_text("\n".join([header, first, second.replace(",done,", ",cancelled,")]) + "\n")
    again = _sweep(*SMALL, "--out", str(out), quiet=False)
    assert again.returncode == 0, again.stderr[-2000:]
    # Its progress line ends full, counting the row it kept.
    assert f"[{'#' * 30}] 4/4 plans  " in again.stderr.splitlines()[-1], again.stderr[-500:]
    resumed = _read(out)
    assert len(resumed) == 4
    assert resumed[0] == rows[0]
    assert resumed[1]["status"] == "done"
    strip = lambda r: {k: v for k, v in r.items() if k != "planning_time_s"}  # noqa: E731
    assert [strip(r) for r in resumed] == [strip(r) for r in rows]  # same seeds, same plans


def test_sweep_cli_parquet(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    out = tmp_path / "t.parquet"
    run = _sweep("--grid", "grip_force=10,12", "--time-limit", "20", "--out", str(out))
    assert run.returncode == 0, run.stderr[-2000:]
    table = pq.read_table(out)
    assert table.column_names == list(TABLE_COLUMNS)
    assert table.column("grip_force").to_pylist() == [10.0, 12.0]
    assert table.column("status").to_pylist() == ["done", "done"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--grid", "mass=1:2:3"), "--grid 'mass=1:2:3'"),
        (("--grid", "grip_force=-1,9"), "grip_force"),
        (("--grid", "grip_force=1,2"), "grip_force: the grasp alone cannot hold"),  # all refused
        (("--out", "t.txt"), ".csv or .parquet"),
        (("--trials", "0"), "--trials"),
    ],
)
def test_sweep_cli_errors(tmp_path, args, message):
    run = subprocess.run(
        [str(BIN / "prepush"), "sweep", QUICK, "--workers", "1", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert run.returncode == 2
    assert message in run.stderr


def test_batch_sweep_table_maps_and_page(api):
    body = {
        "scenario": QUICK,
        "grid": {"pusher_friction": [0.6, 0.9], "grip_force": [10.0, 12.0]},
        "trials": 2,
        "seed": 4,
        "time_limit": 20.0,
        "max_iterations": 300,
    }
    r = api.post("/api/batches", json=body)
    assert r.status_code == 202, r.text
    batch = r.json()
    assert batch["size"] == 8
    from conftest import wait_for_job

    for job_id in batch["jobs"]:
        wait_for_job(api, job_id)
    rows = list(csv.DictReader(io.StringIO(api.get(f"/api/batches/{batch['id']}/table").text)))
    assert [int(r["index"]) for r in rows] == list(range(8))
    assert [int(r["seed"]) for r in rows] == [4, 5] * 4
    assert {(r["pusher_friction"], r["grip_force"]) for r in rows} == {
        ("0.6", "10.0"),
        ("0.6", "12.0"),
        ("0.9", "10.0"),
        ("0.9", "12.0"),
    }
    m = api.get(f"/api/batches/{batch['id']}/maps").json()
    assert (m["x"], m["y"], m["axes"]) == (
        "pusher_friction",
        "grip_force",
        ["pusher_friction", "grip_force", "seed"],
    )
    for i, grip in enumerate(m["y_values"]):
        for j, mu in enumerate(m["x_values"]):
            cell = [r for r in rows if float(r["grip_force"]) == grip]
            cell = [r for r in cell if float(r["pusher_friction"]) == mu]
            assert m["success_rate"][i][j] == sum(r["found"] == "True" for r in cell) / 2
    png = api.get(f"/api/batches/{batch['id']}/maps.png", params={"x": "grip_force"})
    assert png.status_code == 200 and png.content.startswith(PNG)
    bad = api.get(f"/api/batches/{batch['id']}/maps", params={"x": "mass"})
    assert bad.status_code == 422
    page = api.get(f"/batches/{batch['id']}")
    assert page.status_code == 200 and "maps.png" in page.text
    listed = api.get("/api/batches").json()["batches"]
    assert listed[0]["id"] == batch["id"] and listed[0]["finished"] == 8
    assert "/batches/" in api.get("/").text
    assert api.get("/api/batches/nope/table").status_code == 404


# The grasp alone holds the square prism at its start (the COM on the patch centre, so no
# torque) while 2 mu F (1 - hold margin) >= m g: with m = 0.202 kg, mu = 0.5 and the 15%
# margin, F >= 0.202 * 9.81 / (2 * 0.5 * 0.85) = 2.33 N. At 2 N a plan is not even asked
# for; at the built-in's 9.6 N it is.
REFUSED_GRIP, HELD_GRIP = 2.0, 9.6


def test_sweep_cli_records_a_cell_the_grasp_cannot_hold(tmp_path):
    out = tmp_path / "grip.csv"
    grid = f"grip_force={REFUSED_GRIP},{HELD_GRIP}"
    run = _sweep("--grid", grid, "--time-limit", "20", "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr[-2000:]
    refused, held = _read(out)
    assert (refused["status"], refused["found"]) == ("refused", "False")
    assert refused["error"].startswith("refused: start: the grasp alone cannot hold")
    assert refused["planning_time_s"] == "" and refused["tree_size"] == ""
    assert (held["status"], held["found"]) == ("done", "True")
    summary = json.loads(run.stdout)["summary"]
    assert summary["by_status"] == {"refused": 1, "done": 1}
    assert summary["success_rate"] == 0.5  # the refused cell is one where the regrasp fails
    # A value out of bounds still refuses the whole sweep, naming the field.
    bad = _sweep("--grid", "grip_force=-1,9.6", "--out", str(tmp_path / "bad.csv"))
    assert bad.returncode == 2 and "grip_force" in bad.stderr


def test_batch_records_a_cell_the_grasp_cannot_hold(api):
    from conftest import wait_for_job

    body = {"scenario": QUICK, "grid": {"grip_force": [REFUSED_GRIP, HELD_GRIP]}}
    r = api.post("/api/batches", json=body | {"time_limit": 20.0})
    assert r.status_code == 202, r.text
    refused_id, held_id = r.json()["jobs"]
    refused = api.get(f"/api/plans/{refused_id}").json()
    assert refused["status"] == "refused" and refused["plan"] is None
    assert "start: the grasp alone cannot hold" in refused["error"]
    assert wait_for_job(api, held_id)["status"] == "done"
    batch = api.get(f"/api/batches/{r.json()['id']}").json()
    assert batch["summary"]["by_status"] == {"refused": 1, "done": 1}
    assert batch["summary"]["all_finished"] and batch["summary"]["success_rate"] == 0.5
    m = api.get(f"/api/batches/{r.json()['id']}/maps").json()
    assert m["x_values"] == [REFUSED_GRIP, HELD_GRIP] and m["success_rate"] == [[0.0, 1.0]]
    # A plan on its own is still refused up front, the grip named.
    one = api.post("/api/plans", json={"scenario": QUICK, "grip_force": REFUSED_GRIP})
    assert one.status_code == 422 and "grip_force" in one.text
    # A refused job is finished: it can be deleted like any other.
    assert api.delete(f"/api/plans/{refused_id}").status_code == 204
