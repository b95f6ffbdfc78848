"""uvms-bench on tiny configurations: each subcommand's JSON, CSV and figures, the exact
allocators' gaps, the Dask path against the process pool, and one-line bad-input errors.

A fast valve turn (90 deg/s instead of 3.75, a 2 s run) keeps every closed-loop run to
a fraction of a second; the numbers are not the paper's, the plumbing is the same.
"""

from __future__ import annotations

import csv
import json

import matplotlib.image
import numpy as np
import pytest

from allocation import Status, available_allocators, make_allocator
from benchmarks import problems as problem_sets
from benchmarks.cli import main
from benchmarks.options import settings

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
    assert set(report["allocators"]) == {"fixed", *available_allocators()}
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
        assert sum(entry["status_counts"].values()) == entry["summary"]["n_steps"]
    assert set(report["allocators"]["qp"]["status_counts"]) == {"optimal"}
    assert "bounds viol" in out
    assert report["allocators"]["taguchi"]["weights_max"] is not None
    for table in ("Tables 7-8", "Table 9", "Table 10", "Table 11"):
        assert table in out
    names = {path.rsplit("/", 1)[-1] for path in report["plots"]}
    assert names == {"valve_error.png", "torques_thrust.png", "max_joint_torque.png",
                     "max_torque_per_joint.png", "weights.png"}
    _check_pngs(report["plots"])


@pytest.mark.skipif("nlp:ipopt" not in available_allocators(), reason="IPOPT not available")
def test_valve_prints_the_nlp_closed_loop_against_qp(tmp_path, capsys):
    out = _run(capsys, "valve", *VALVE, "--allocators", "qp,nlp:ipopt", "--workers", "1",
               "--json", str(tmp_path / "v.json"))
    report = _json(tmp_path / "v.json")
    target = report["relative_targets"]["nlp:ipopt"]
    walls = {name: report["allocators"][name]["summary"]["wall_time_s"]
             for name in ("qp", "nlp:ipopt")}
    assert target["baseline"] == "qp" and target["target"] == 5.0
    assert target["ratio"] == pytest.approx(walls["nlp:ipopt"] / walls["qp"])
    assert target["met"] == (target["ratio"] <= 5.0)
    assert "target nlp:ipopt: run at most 5x qp's: " in out
    assert set(report["allocators"]["nlp:ipopt"]["status_counts"]) == {"optimal"}


def test_default_scenario_is_paper(tmp_path, capsys):
    out = _run(capsys, *VALVE, "--count", "3", "--snapshot-allocators", "qp,wpi,taguchi",
               "--workers", "1", "--plots", str(tmp_path / "out"),
               "--json", str(tmp_path / "p.json"))
    report = _json(tmp_path / "p.json")
    assert report["config"]["command"] == "paper"
    # The main job's valve allocators are data/bench.toml's (nlp:ipopt joined them).
    assert list(report["valve"]["allocators"]) == settings()["default"]["valve_allocators"]
    assert list(report["valve"]["allocators"])[:3] == ["fixed", "taguchi", "qp"]
    assert set(report["snapshots"]["allocators"]) == {"qp", "wpi", "taguchi"}
    assert SNAPSHOT_KEYS <= set(report["snapshots"]["allocators"]["qp"])
    assert "Table 9" in out and "gap med" in out
    _check_pngs(report["valve"]["plots"])


STATUS_HEADER = ("optimal", "subopt", "bounds viol", "infeas", "failed")


@pytest.mark.parametrize(("problems", "count"), [
    ("uvms", 12), ("bluerov2_heavy", 40), ("hexarotor", 40), ("families", 26)])
def test_solvers_problem_sets(tmp_path, capsys, problems, count):
    out = _run(capsys, "solvers", "--problems", problems, "--count", str(count), "--repeat", "1",
               "--allocators", "qp,wpi,taguchi,qp:daqp", "--json", str(tmp_path / "r.json"))
    report = _json(tmp_path / "r.json")
    assert report["problems"] == problems and report["count"] == count
    assert report["config"]["problems"] == problems
    assert f"(--problems {problems}, seed 0)" in out
    header = next(line for line in out.splitlines() if line.startswith("allocator"))
    assert all(word in header for word in STATUS_HEADER)
    assert "qp / daqp direct:" in out and "wpi / numpy closed form:" in out
    assert set(report["exact"]) == {"qp", "qp:daqp"}  # by tags, not names
    entries = report["allocators"]
    for name in ("qp", "wpi", "taguchi", "qp:daqp"):
        assert sum(entries[name]["status_counts"].values()) == count
        assert name in out
    qp = entries["qp"]["status_counts"]
    if problems != "families":
        # A real run's statuses on the vehicles: the exact default never fails nor breaks
        # a bound; the bound-blind pseudoinverse says so when it breaks one.
        assert qp.get("failed", 0) == 0 and qp.get("bounds_violated", 0) == 0
        assert qp.get("optimal", 0) + qp.get("infeasible", 0) == count
        assert entries["qp"]["bound_violation_max"] <= 1e-9 * 50
    if problems in ("bluerov2_heavy", "hexarotor"):
        assert entries["wpi"]["status_counts"].get("bounds_violated", 0) > 0
        assert entries["wpi"]["status_counts"].get("optimal", 0) == 0


@pytest.mark.parametrize("problems", ["bluerov2_heavy", "hexarotor"])
def test_wpi_reports_broken_bounds_on_the_vehicles(problems):
    generated = problem_sets.PROBLEM_SETS[problems].generate(60, 1)
    wpi, qp = make_allocator("wpi"), make_allocator("qp")
    statuses = []
    for problem in generated:
        result = wpi.allocate(problem)
        statuses.append(result.status)
        broken = result.bound_violation > 1e-9 * problem.bound_scale
        assert not (broken and result.success), (result.status, result.bound_violation)
        if broken and result.residual <= 1e-8 * problem.demand_scale:
            assert result.status is Status.BOUNDS_VIOLATED
        exact = qp.allocate(problem)
        assert exact.status in (Status.OPTIMAL, Status.INFEASIBLE), exact.info
        assert exact.bound_violation <= 1e-9 * problem.bound_scale
    assert Status.BOUNDS_VIOLATED in statuses and Status.SUBOPTIMAL in statuses


def test_problem_sets_are_seeded_and_mixed():
    for name, chosen in problem_sets.PROBLEM_SETS.items():
        first, again = chosen.generate(5, 3), chosen.generate(5, 3)
        assert all(np.array_equal(a.A, b.A) and np.array_equal(a.b, b.b)
                   for a, b in zip(first, again, strict=True)), name
        assert not np.array_equal(first[0].b, chosen.generate(5, 4)[0].b), name
    qp = make_allocator("qp")
    for name in ("bluerov2_heavy", "hexarotor"):
        generated = problem_sets.PROBLEM_SETS[name].generate(300)
        results = [qp.allocate(problem) for problem in generated]
        unreachable = sum(result.status is Status.INFEASIBLE for result in results)
        active = sum(result.status is Status.OPTIMAL and bool(np.any(
            (result.tau <= problem.lower + 1e-7 * problem.bound_scale)
            | (result.tau >= problem.upper - 1e-7 * problem.bound_scale)))
            for result, problem in zip(results, generated, strict=True))
        # Most reachable, some with an active bound at the optimum, a few unreachable.
        assert 0 < unreachable <= 30, (name, unreachable)
        assert active >= 15, (name, active)


def test_bluerov2_heavy_matrix_reproduces_ardusub_factors():
    A = problem_sets.bluerov2_matrix()
    F = problem_sets.bluerov2_factors()  # (8 motors, 6 axes): surge sway heave roll pitch yaw
    assert A.shape == (6, 8)
    c = np.cos(np.radians(45.0))
    # ArduSub SUB_FRAME_VECTORED_6DOF: motor 1 forward -1, lateral +1, yaw +1; motor 5 roll
    # +1, pitch -1, throttle -1; motors 1-4 horizontal, 5-8 vertical.
    assert F[0].tolist() == [-1.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert F[4].tolist() == [0.0, 0.0, -1.0, 1.0, -1.0, 0.0]
    np.testing.assert_allclose(A[0], c * np.array([-1, -1, 1, 1, 0, 0, 0, 0]))
    np.testing.assert_allclose(A[2], [0, 0, 0, 0, -1, -1, -1, -1])
    assert not A[[0, 1, 5]][:, 4:].any() and not A[[2, 3, 4]][:, :4].any()
    # Every axis is balanced (each factor column sums to zero but heave's), and the axes are
    # orthogonal with equal norms, so ArduSub's mixer is A's minimum-norm inverse, axis by axis.
    sums = F.sum(axis=0)
    assert sums.tolist() == [0.0, 0.0, -4.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(F.T @ F, 4.0 * np.eye(6))
    scales = problem_sets.bluerov2_axis_scales()
    np.testing.assert_allclose(np.linalg.pinv(A), F / (4.0 * scales), atol=1e-12)
    np.testing.assert_allclose(scales[5], (0.156 + 0.111) * c)
    data = problem_sets._data("bluerov2_heavy")
    assert tuple(data["demand"]["axes"]) == problem_sets.BLUEROV2_AXES
    problem = problem_sets.bluerov2_heavy_problems(1)[0]
    assert problem.lower.tolist() == [-40.0] * 8 and problem.upper.tolist() == [50.0] * 8


def test_hexarotor_matrix_reproduces_px4_and_arducopter():
    A = problem_sets.hexarotor_matrix()
    assert A.shape == (4, 6)
    np.testing.assert_array_equal(A[3], np.ones(6))  # thrust row: Ct = 1 per motor
    # PX4 hex_x.toml and ArduCopter's HEXA X (roll cos(angle + 90), pitch cos(angle), yaw
    # +-1 for CCW / CW, times Cm = 0.05) give the same rows.
    arducopter = problem_sets._data("hexarotor")["arducopter"]
    angle = np.radians(arducopter["angle_deg"])
    np.testing.assert_allclose(A[0], np.cos(angle + np.pi / 2), atol=1e-6)
    np.testing.assert_allclose(A[1], np.cos(angle), atol=1e-6)
    np.testing.assert_allclose(A[2], 0.05 * np.array(arducopter["yaw_factor"]))
    # Balanced: equal commands give pure thrust; three motors spin each way.
    np.testing.assert_allclose(A[:3].sum(axis=1), 0.0, atol=1e-6)
    np.testing.assert_allclose(A @ np.full(6, 0.5), [0, 0, 0, 3], atol=1e-6)
    problem = problem_sets.hexarotor_problems(1)[0]
    assert problem.lower.tolist() == [0.0] * 6 and problem.upper.tolist() == [1.0] * 6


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
    for workers, kind in (("1", "one"), ("2", "pool")):
        _run(capsys, *snapshots, "--workers", workers, "--json", str(tmp_path / f"{kind}_s.json"))
        _run(capsys, *valve, "--workers", workers, "--json", str(tmp_path / f"{kind}_v.json"))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        _run(capsys, *snapshots, "--scheduler", address, "--json", str(tmp_path / "dask_s.json"))
        _run(capsys, *valve, "--scheduler", address, "--json", str(tmp_path / "dask_v.json"))
    # Identical results in this process, on a pool (this process and a worker process,
    # tasks longest first, snapshot tasks split in parts) and on a Dask cluster.
    for kind in ("s", "v"):
        one, pool, dask = (_json(tmp_path / f"{where}_{kind}.json")["allocators"]
                           for where in ("one", "pool", "dask"))
        assert _without_timing(one) == _without_timing(pool) == _without_timing(dask)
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
    (["solvers", "--problems", "mars"], "--problems: unknown problem set 'mars'; available: "
                                        "uvms, bluerov2_heavy, hexarotor, families"),
    (["solvers", "--problems", "hexarotor", "--allocators", "fixed"],
     "applies only to --problems uvms"),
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


# -- third-party output: none unless asked ------------------------------------------------
#
# A child process runs the code with Python's sys.stdout and sys.stderr replaced by
# recorders that note who wrote (the innermost frame of this repository on the stack),
# and with its file descriptors 1 and 2 captured by the parent. Whatever reaches the
# descriptors was written by C (HiGHS, IPOPT), by a worker process or around Python;
# whatever the recorders saw from outside benchmarks/ (CasADi's messages go through
# Python's sys.stderr, warnings too) is a leak as well, named by its call site.

_RECORDER = r'''
import io, json, os, sys, traceback
root, out_path, mode, payload = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
records = []

def _origin():
    frame = sys._getframe(2)
    first = f"{frame.f_code.co_filename}:{frame.f_lineno}"
    while frame is not None:
        name = os.path.realpath(frame.f_code.co_filename)
        if name.startswith(root + os.sep) and os.sep + ".venv" + os.sep not in name:
            return first, f"{os.path.relpath(name, root)}:{frame.f_lineno}"
        frame = frame.f_back
    return first, ""

class Recorder(io.TextIOBase):
    def __init__(self, name):
        self.name = name
    def writable(self):
        return True
    def write(self, text):
        first, ours = _origin()
        records.append([self.name, first, ours, text])
        return len(text)

sys.stdout, sys.stderr = Recorder("stdout"), Recorder("stderr")
code = None
try:
    if mode == "cli":
        from benchmarks.cli import main
        code = main(payload)
    else:
        exec(compile(payload[0], "<test code>", "exec"), {"__name__": "__main__"})
        code = 0
except BaseException:
    records.append(["exception", "", "", traceback.format_exc()])
with open(out_path, "w") as handle:
    json.dump({"code": code, "records": records}, handle)
'''


def _recorded(tmp_path, mode: str, *payload: str) -> tuple[int | None, str, list]:
    """Run ``payload`` (CLI arguments, or code) in a child; its exit code, what reached its
    file descriptors 1 and 2, and the Python-level writes from outside ``benchmarks/``
    (``[stream, writer, innermost repository frame, text]``)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / f"recorded-{len(list(tmp_path.glob('recorded-*')))}.json"
    done = subprocess.run([sys.executable, "-c", _RECORDER, str(root), str(out), mode,
                           *payload], capture_output=True, text=True, cwd=root, timeout=300)
    recorded = json.loads(out.read_text())
    leaks = [record for record in recorded["records"]
             if not (mode == "cli" and record[2].startswith("benchmarks/"))]
    return recorded["code"], done.stdout + done.stderr, leaks


def _describe(leaks: list) -> str:
    """The leaks, consecutive writes of one call site joined (CasADi writes in pieces)."""
    joined: list[list[str]] = []
    for stream, writer, ours, text in leaks:
        where = f"{stream} from {ours or writer}"
        if joined and joined[-1][0] == where:
            joined[-1][1] += text
        else:
            joined.append([where, text])
    return "\n".join(f"{where}: {text!r}" for where, text in joined[:20])


class ThirdPartyOutputError(AssertionError):
    """Output that no code of ours wrote."""


def _assert_quiet(code, descriptors: str, leaks: list) -> None:
    assert code == 0, _describe(leaks)  # a crash, not a leak
    if leaks or descriptors:
        raise ThirdPartyOutputError(f"{_describe(leaks)}\ndescriptors: {descriptors[:2000]!r}")


QUIET_RUNS = {
    # The main job (default = paper; short settings, every allocator in its snapshots).
    "paper": ["--duration", "2", "--set", "trajectory.speed_deg_per_s=90", "--count", "3",
              "--no-progress", "--no-plots"],
    "solvers_all": ["solvers", "--allocators", "all", "--count", "50", "--repeat", "1"],
    "solvers_families": ["solvers", "--problems", "families", "--allocators", "all",
                         "--count", "50", "--repeat", "1"],
}

@pytest.mark.parametrize("run", ["paper", "solvers_all", "solvers_families"])
def test_cli_prints_no_third_party_output(tmp_path, run):
    _assert_quiet(*_recorded(tmp_path, "cli", *QUIET_RUNS[run]))


QUIET_LIBRARY = {
    # Every registered allocator, made and used as the README says, on UVMS problems.
    "registered_on_uvms": """
import numpy as np
import models
from allocation import available_allocators, make_allocator
point = models.operating_point()
for name in available_allocators():
    allocator = make_allocator(name)
    for problem in (point.problem, point.problem.updated(b=50 * point.u)):
        allocator.allocate(problem)
        allocator.reallocate(problem)
""",
    "highs_made_directly": """
from allocation import AllocationProblem
from allocation.qp.qpsolvers_backend import QpsolversAllocator
QpsolversAllocator("highs").allocate(AllocationProblem([[1.0, 1.0]], [1.0], [1.0, 1.0]))
""",
    "ipopt_fixed_bounds": """
from allocation import AllocationProblem, make_allocator
problem = AllocationProblem([[1.0, 1.0]], [2.0], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0])
make_allocator("nlp:ipopt").allocate(problem)
""",
    "ipopt_huge_warm_start": """
import numpy as np
from allocation import AllocationProblem, make_allocator
problem = AllocationProblem([[1.0, 1.0]], [2.0], [1.0, 1.0])
make_allocator("nlp:ipopt").allocate(problem, warm_start=np.full(2, 1e300))
""",
    "conformance_on_qp": """
from allocation import make_allocator
from allocation.testing.conformance import check_allocator
check_allocator(lambda: make_allocator("qp"), count=26, repeat_rtol=1e-9)
""",
}


@pytest.mark.parametrize("case", list(QUIET_LIBRARY))
def test_library_prints_no_third_party_output(tmp_path, case):
    if "ipopt" in case and "nlp:ipopt" not in available_allocators():
        pytest.skip("IPOPT not available")
    _assert_quiet(*_recorded(tmp_path, "code", QUIET_LIBRARY[case]))


def test_allocator_names_all_and_the_options_they_name():
    from benchmarks.options import allocator_names

    registered = available_allocators()
    assert allocator_names("all") == registered
    assert allocator_names("all,fixed") == [*registered, "fixed"]
    assert allocator_names("all", skip="qp,wpi") == [n for n in registered if n not in
                                                     ("qp", "wpi")]
    with pytest.raises(ValueError, match=r"^--skip: unknown allocator\(s\) nosuch"):
        allocator_names(None, skip="nosuch")
    with pytest.raises(ValueError, match=r"^--snapshot-allocators: unknown allocator\(s\) x"):
        allocator_names("x", option="--snapshot-allocators")
    with pytest.raises(ValueError, match=r"^--allocators: no allocator left"):
        allocator_names("qp", skip="qp")
