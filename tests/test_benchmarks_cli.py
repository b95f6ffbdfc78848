"""uvms-bench on tiny configurations: each subcommand's JSON, CSV and figures, the exact
allocators' gaps, the Dask path against the process pool, and one-line bad-input errors.

A fast valve turn (90 deg/s instead of 3.75, a 2 s run) keeps every closed-loop run to
a fraction of a second; the numbers are not the paper's, the plumbing is the same.
"""

from __future__ import annotations

import csv
import json

import matplotlib.image
import pytest

from allocation import available_allocators
from benchmarks.cli import main

FAST_TURN = ["--set", "trajectory.speed_deg_per_s=90", "--no-progress"]
VALVE = ["--duration", "2", *FAST_TURN]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SNAPSHOT_KEYS = {"gap_median", "gap_p95", "gap_max", "time_median_s", "time_p99_s",
                 "status_counts"}
SUMMARY_KEYS = {"max_abs_tau", "final_valve_error_deg", "max_valve_error_deg",
                "max_constraint_violation", "joint_torque_sq_sum", "alloc_time_median_s"}
# What depends on the wall clock, hence differs between two runs of the same seed.
TIMING = ("time", "wall", "budget")


def _run(capsys, *argv: str) -> str:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


def _json(path) -> dict:
    return json.loads(path.read_text())


def _without_timing(value):
    if isinstance(value, dict):
        return {key: _without_timing(item) for key, item in value.items()
                if not any(word in key for word in TIMING)}
    if isinstance(value, list):
        return [_without_timing(item) for item in value]
    return value


def _check_pngs(paths) -> None:
    assert paths
    for path in paths:
        with open(path, "rb") as handle:
            assert handle.read(8) == PNG_SIGNATURE
        image = matplotlib.image.imread(path)
        assert image.shape[0] > 100 and image.shape[1] > 100
        assert image.std() > 0  # not a blank canvas


def test_snapshots_json_csv_and_exact_gaps(tmp_path, capsys):
    out = _run(capsys, "snapshots", *FAST_TURN, "--count", "6", "--repeat", "1",
               "--scenarios", "paper,rusty_current", "--workers", "1",
               "--json", str(tmp_path / "s.json"), "--csv", str(tmp_path / "s.csv"))
    report = _json(tmp_path / "s.json")
    assert set(report["allocators"]) == {*available_allocators()}
    assert report["problems"] == 12 and report["reference_optimal"] == 12
    # f* is the best optimal objective of all exact allocators, so a qp (or any exact
    # allocator) that stops above the others shows gap_max > 0, and one that gets below
    # them without claiming optimality (a broken bound) shows gap_min < 0.
    assert not report["reference_run"]
    assert set(report["reference"]) == {name for name in report["allocators"]
                                        if report["allocators"][name]["exact"]}
    assert ("f* the least objective with status optimal of the exact "
            + ", ".join(report["reference"])) in out
    for name, entry in report["allocators"].items():
        assert SNAPSHOT_KEYS <= set(entry), name
        assert sum(entry["status_counts"].values()) == 12
        assert name in out
        if entry["exact"]:
            assert entry["gap_max"] <= 1e-6, (name, entry["gap_max"])
            assert entry["gap_min"] >= -1e-6, (name, entry["gap_min"])
            assert entry["status_counts"] == {"optimal": 12}
    assert report["config"]["seeds"] == [0] and "numpy" in report["versions"]
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert lines[0].startswith("# command") and any(line.startswith("# config") for line in lines)
    rows = list(csv.DictReader(line for line in lines if not line.startswith("#")))
    assert {row["name"] for row in rows} == set(report["allocators"])
    assert "status_counts.optimal" in rows[0] and "gap_p95" in rows[0]


def test_valve_tables_json_and_plots(tmp_path, capsys):
    plots = tmp_path / "figures"
    out = _run(capsys, "valve", *VALVE, "--allocators", "fixed,taguchi,qp", "--workers", "1",
               "--plots", str(plots), "--json", str(tmp_path / "v.json"))
    report = _json(tmp_path / "v.json")
    assert list(report["allocators"]) == ["fixed", "taguchi", "qp"]
    for entry in report["allocators"].values():
        assert SUMMARY_KEYS <= set(entry["summary"])
    assert report["allocators"]["taguchi"]["weights_max"] is not None
    for table in ("Tables 7-8", "Table 9", "Table 10", "Table 11"):
        assert table in out
    names = {path.rsplit("/", 1)[-1] for path in report["plots"]}
    assert names == {"valve_error.png", "torques_thrust.png", "max_joint_torque.png",
                     "max_torque_per_joint.png", "weights.png"}
    _check_pngs(report["plots"])


def test_default_scenario_is_paper(tmp_path, capsys):
    out = _run(capsys, *VALVE, "--count", "3", "--snapshot-allocators", "qp,wpi,taguchi",
               "--workers", "1", "--plots", str(tmp_path / "out"),
               "--json", str(tmp_path / "p.json"))
    report = _json(tmp_path / "p.json")
    assert report["config"]["command"] == "paper"
    assert list(report["valve"]["allocators"]) == ["fixed", "taguchi", "qp"]
    assert set(report["snapshots"]["allocators"]) == {"qp", "wpi", "taguchi"}
    assert SNAPSHOT_KEYS <= set(report["snapshots"]["allocators"]["qp"])
    assert "Table 9" in out and "gap med" in out
    _check_pngs(report["valve"]["plots"])


@pytest.mark.parametrize("argv", [
    ["solvers", "--count", "4", "--repeat", "1", "--allocators", "qp,wpi,qp:daqp"],
    ["taguchi", "--count", "3", "--repeat", "1"],
])
def test_solvers_and_taguchi(tmp_path, capsys, argv):
    out = _run(capsys, *argv, "--json", str(tmp_path / "r.json"), "--csv", str(tmp_path / "r.csv"))
    report = _json(tmp_path / "r.json")
    assert report["count"] == int(argv[2]) and "versions" in report and out
    if argv[0] == "taguchi":
        assert set(report["loop_over_batched"]) == {"loop: 216 numpy closed forms",
                                                    "loop: 216 library single calls"}
    assert (tmp_path / "r.csv").read_text().count("\n") > 3


def test_dask_matches_process_pool(tmp_path, capsys):
    distributed = pytest.importorskip("dask.distributed")
    snapshots = ["snapshots", *FAST_TURN, "--count", "4", "--repeat", "1",
                 "--allocators", "qp,taguchi,fixed", "--scenarios", "paper,rusty"]
    valve = ["valve", *VALVE, "--allocators", "fixed,qp", "--seeds", "0,1"]
    _run(capsys, *snapshots, "--workers", "2", "--json", str(tmp_path / "pool_s.json"))
    _run(capsys, *valve, "--workers", "2", "--json", str(tmp_path / "pool_v.json"))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        _run(capsys, *snapshots, "--scheduler", address, "--json", str(tmp_path / "dask_s.json"))
        _run(capsys, *valve, "--scheduler", address, "--json", str(tmp_path / "dask_v.json"))
    for kind, key in (("s", "allocators"), ("v", "allocators")):
        pool, dask = _json(tmp_path / f"pool_{kind}.json"), _json(tmp_path / f"dask_{kind}.json")
        assert _without_timing(pool[key]) == _without_timing(dask[key])
    runs = _json(tmp_path / "dask_v.json")["allocators"]["qp"]["runs"]
    assert [run["seed"] for run in runs] == [0, 1]


@pytest.mark.parametrize(("argv", "message"), [
    (["snapshots", "--allocators", "qp,nope"], "unknown allocator(s) nope"),
    (["valve", "--allocators", "bogus"], "unknown allocator(s) bogus"),
    (["snapshots", "--count", "-3"], "--count"),
    (["solvers", "--repeat", "0"], "--repeat"),
    (["valve", "--duration", "-1"], "--duration"),
    (["valve", "--duration", "5"], "shorter than the valve turn"),
    (["valve", "--workers", "0"], "--workers"),
    (["valve", "--seeds", "0,x"], "--seeds"),
    (["snapshots", "--scenarios", "moon"], "unknown scenario(s) moon"),
    (["valve", "--set", "plant.nope=1"], "plant.nope"),
    (["valve", "--json", "/nonexistent-dir/out.json"], "does not exist"),
    (["snapshots", "--csv", "/"], "is a directory"),
    (["--plots", "/proc/no-such/figures"], "cannot write in directory"),
    (["solvers", "--seed", "-1"], "--seed"),
])
def test_bad_input_one_line_exit_2(capsys, argv, message):
    assert main(argv) == 2
    _, err = capsys.readouterr()
    assert message in err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err


def _task_result(objectives: dict[str, list[float]], statuses: dict[str, list[str]],
                 reference=None) -> dict:
    count = len(next(iter(objectives.values())))
    return {"times": [0.0] * count, "reference": reference,
            "allocators": {name: {"objective": values, "residual": [0.0] * count,
                                  "bound_violation": [0.0] * count,
                                  "status": statuses[name], "time_s": [1e-4] * count}
                           for name, values in objectives.items()}}


def test_snapshot_gap_is_to_the_best_exact_allocator():
    from benchmarks.snapshots_bench import SnapshotTask, summarize_snapshots

    def summary(names, result):
        task = SnapshotTask("paper", 0, {}, None, 1.0, 3, 1, tuple(names))
        return summarize_snapshots([task], [result], budget_s=1e-3, search_budget_s=5e-2,
                                   gap_floor=1e-9)

    opt, sub = "optimal", "suboptimal"
    # qp stops 1 % above qp:daqp on problem 0; nlp:ipopt gets below both on problem 1
    # without claiming optimality (it broke a bound), so it is no reference there;
    # problem 2 has no optimal exact result, so no reference and no gap.
    report = summary(["qp", "qp:daqp", "nlp:ipopt", "wpi"], _task_result(
        {"qp": [2.02, 1.0, 5.0], "qp:daqp": [2.0, 1.0, 5.0], "nlp:ipopt": [2.0, 0.5, 5.0],
         "wpi": [4.0, 1.5, 6.0]},
        {"qp": [opt, opt, sub], "qp:daqp": [opt, opt, "failed"], "nlp:ipopt": [opt, sub, sub],
         "wpi": [sub, sub, sub]}))
    assert report["reference"] == ["qp", "qp:daqp", "nlp:ipopt"]
    assert not report["reference_run"] and report["reference_optimal"] == 2
    gaps = {name: (e["gap_min"], e["gap_max"]) for name, e in report["allocators"].items()}
    assert gaps["qp"] == pytest.approx((0.0, 0.01))
    assert gaps["qp:daqp"] == pytest.approx((0.0, 0.0))
    assert gaps["nlp:ipopt"] == pytest.approx((-0.5, 0.0))
    assert gaps["wpi"] == pytest.approx((0.5, 1.0))
    # No exact allocator compared: qp's recorded reference run is f* where it is optimal.
    report = summary(["wpi"], _task_result(
        {"wpi": [4.0, 1.5, 6.0]}, {"wpi": [sub, sub, sub]},
        reference={"objective": [2.0, 1.0, 5.0], "status": [opt, opt, "failed"]}))
    assert report["reference"] == ["qp"] and report["reference_run"]
    assert report["reference_optimal"] == 2
    assert (report["allocators"]["wpi"]["gap_min"],
            report["allocators"]["wpi"]["gap_max"]) == pytest.approx((0.5, 1.0))
