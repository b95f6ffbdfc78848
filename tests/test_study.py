"""``uvms-bench study`` (issue 11): Wilson intervals, the range file and its checks, seeded
draws and their redraws, paired runs, claims on known runs, sensitivities, divergences,
bad input, and the same results on one worker, a process pool and a Dask cluster.

The closed-loop runs here are tiny (a 5 deg turn in 2 s, 2 draws) so that the file
stays within seconds; the 200-draw study is the README's.
"""

from __future__ import annotations

import json
import math
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import study_bench, study_draws, study_stats
from benchmarks.cli import main
from benchmarks.options import scenario_overrides
from benchmarks.study_bench import TIMING_KEYS
from models import load_params

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = shutil.which("uvms-bench", path=str(Path(sys.executable).parent))
COMMAND = [SCRIPT] if SCRIPT else [sys.executable, "-m", "benchmarks"]
TINY = ["--turn-deg", "5", "--duration", "2", "--no-progress"]
SCENARIOS = ["paper", "rusty", "clean", "strong_current", "rusty_current"]
Z95 = 1.959963984540054


def _prepared(ranges=None, overrides=(), scenarios=("paper", "clean"), turn=5.0, duration=2.0):
    return study_bench.prepare(["fixed"], list(scenarios), ranges=ranges, overrides=overrides,
                               turn_deg=turn, duration=duration)


def _write(tmp_path, text: str) -> str:
    path = tmp_path / "ranges.toml"
    path.write_text(text)
    return str(path)


# --- Wilson -----------------------------------------------------------------------------

def test_wilson_against_closed_forms_and_scipy():
    from scipy.stats import binomtest

    wilson = study_stats.wilson
    for n in (1, 7, 10, 200):
        # k = 0 and k = n have closed forms: [0, z^2 / (n + z^2)] and [n / (n + z^2), 1].
        assert wilson(0, n) == pytest.approx((0.0, Z95**2 / (n + Z95**2)), abs=1e-12)
        assert wilson(n, n) == pytest.approx((n / (n + Z95**2), 1.0), abs=1e-12)
    # The textbook example: 5 of 10 -> 0.2366 .. 0.7634 (Newcombe 1998).
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=5e-5)
    for k, n in ((1, 3), (17, 40), (123, 200), (199, 200)):
        reference = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson(k, n) == pytest.approx((reference.low, reference.high), abs=1e-12)
        low, high = wilson(k, n, confidence=0.99)
        assert low < wilson(k, n)[0] and high > wilson(k, n)[1]  # wider at 99 %
    assert all(math.isnan(v) for v in wilson(0, 0))
    with pytest.raises(ValueError):
        wilson(5, 4)


# --- the range file -----------------------------------------------------------------------

def test_shipped_file_accounts_for_every_parameter_with_a_reason():
    base = load_params()
    ranges = _prepared(turn=None, duration=60.0)[2]
    ranged, held = set(ranges.ranges), set(ranges.held)
    assert not ranged & held
    assert ranged | held == set(base), sorted(set(base) - ranged - held)
    shipped = study_draws.study_settings()["held"]
    assert set(shipped) <= set(base), sorted(set(shipped) - set(base))  # none stale
    assert all(r.reason and len(r.reason) > 15 for r in ranges.ranges.values())
    assert all(reason for reason in ranges.held.values())
    # Every [paper] parameter is held; the default +-20 % is the common range.
    assert all(key in held for key in base if key.startswith("paper."))
    relative = [max(r.relative) for r in ranges.ranges.values() if max(r.relative) > 0]
    assert np.median(relative) == 0.2
    assert ranges.ranges["geometry.valve_centre"].spread([0.55, 0.0]) == pytest.approx([0.11, 0.05])


@pytest.mark.parametrize(("text", "message"), [
    ('[ranges."vehicle.mas"]\nrelative = 0.2\nreason = "x"',
     "unknown parameter 'vehicle.mas' (did you mean 'vehicle.mass'?)"),
    ('[ranges."vehicle.mass"]\nrelative = 1.0\nreason = "x"',
     "the range of vehicle.mass (0 .. 80 in scenario paper) leaves it invalid: key "
     "'vehicle.mass' must be > 0, got 0.0"),
    ('[ranges."links.mass"]\nrelative = 1.5\nreason = "x"', "the range of links.mass"),
    ('[ranges."geometry.grasp_radius"]\nabsolute = 0.1\nreason = "x"',
     "key 'geometry.grasp_radius' must be > 0"),
    ('[ranges."plant.valve_rust.coulomb_scale"]\nabsolute = 1.1\nreason = "x"',
     "in scenario clean) leaves it invalid"),
    ('[ranges."plant.current.enabled"]\nrelative = 0.2\nreason = "x"', "is not a number"),
    ('[ranges."trajectory.path_steps"]\nrelative = 0.2\nreason = "x"', "is an integer setting"),
    ('[ranges."vehicle.mass"]\nrelative = 0.2', "needs its reason"),
    ('[ranges."vehicle.mass"]\nrelatve = 0.2\nreason = "x"', "unknown field 'relatve'"),
    ('[ranges."vehicle.linear_drag"]\nrelative = [0.2, 0.2]\nreason = "x"',
     "relative must be a number or a list of 3"),
    ('[ranges."vehicle.mass"]\nrelative = -0.2\nreason = "x"', "finite numbers >= 0"),
    ('[ranges."vehicle.mass"]\nreason = "x"', "give relative and/or absolute"),
    ('[held]\n"vehicle.mass" = "x"\n[ranges."vehicle.mass"]\nrelative = 0.1\nreason = "x"',
     "vehicle.mass is both ranged and held"),
    ('[rangse."vehicle.mass"]\nrelative = 0.2\nreason = "x"', "unknown section [rangse]"),
    ("[ranges]\n", "no [ranges"),
    ("not toml [", "not TOML"),
])
def test_bad_range_files_are_refused_naming_the_option(tmp_path, text, message):
    with pytest.raises(ValueError, match=r"^--ranges ") as caught:
        _prepared(_write(tmp_path, text), scenarios=("paper", "clean"))
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_a_turn_longer_than_the_run_is_refused(tmp_path):
    path = _write(tmp_path, '[ranges."trajectory.ramp_time"]\nrelative = 0.5\nreason = "x"')
    # 5 deg at 3.75 deg/s + 0.5 s = 1.83 s fits in 2 s; with ramps up to 0.75 s it does not.
    _prepared(duration=2.0)
    with pytest.raises(ValueError, match=r"--duration 2 s is shorter than the longest valve"):
        _prepared(path, duration=2.0)


# --- draws ----------------------------------------------------------------------------------

def _draws(runs, seed=0, ranges=None, overrides=(), scenarios=SCENARIOS):
    base, scenario_map, checked = _prepared(ranges, overrides, scenarios)
    return study_bench.make_draws(runs, seed, checked, base, list(scenarios), scenario_map, 2.0)


def test_draws_depend_on_seed_and_index_only():
    five, three = _draws(5), _draws(3)
    assert [d.to_dict() for d in three] == [d.to_dict() for d in five[:3]]
    other = _draws(3, seed=1)
    assert [d.values for d in other] != [d.values for d in three]
    assert len({d.plant_seed for d in five}) == 5
    mass = [d.values["vehicle.mass"] for d in five]
    assert all(32.0 <= m <= 48.0 for m in mass) and len(set(mass)) == 5  # 40 kg +-20 %
    for d in five:  # the scenario's values are the centre of the drawn ones
        centre = scenario_overrides(d.scenario).get("plant.valve_rust.coulomb_scale", 1.25)
        assert abs(d.values["plant.valve_rust.coulomb_scale"] / centre - 1.0) <= 0.2 + 1e-12
        gain = np.array(d.realised["thruster_gain"])
        assert gain.shape == (4,) and np.all(gain != 1.0)


def test_rejected_draws_are_redrawn_counted_and_really_invalid(tmp_path):
    from models import ConfigurationError, UvmsModel, desired_trajectory

    # The valve up to 0.2 m further or nearer: part of the draws leave the arms' reach.
    path = _write(tmp_path, '[ranges."geometry.valve_centre"]\nabsolute = [0.2, 0.0]\n'
                            'reason = "test"')
    base, scenario_map, checked = _prepared(path, scenarios=("paper",))
    draws = study_bench.make_draws(12, 0, checked, base, ["paper"], scenario_map, 2.0)
    assert sum(d.redraws for d in draws) > 0
    assert all(len(d.rejected) == d.redraws for d in draws)
    assert study_bench.redraw_summary(draws)["total"] == sum(d.redraws for d in draws)
    for d in draws:
        # Replay the draw's stream: the same scenario, value, plant seed order; each
        # rejected value must be refused by the kinematics, the kept one accepted.
        rng = np.random.default_rng(np.random.SeedSequence([0, d.index]))
        for attempt in range(d.redraws + 1):
            rng.integers(1)
            u = rng.uniform(-1.0, 1.0, size=2)
            rng.integers(2**31 - 1)
            centre = [0.55 + 0.2 * u[0], 0.0]
            model = UvmsModel.from_params(base.with_overrides(
                {"geometry.valve_centre": centre}))
            if attempt < d.redraws:
                with pytest.raises(ConfigurationError):
                    desired_trajectory(model, 2.0, 0.001)
            else:
                assert d.values["geometry.valve_centre"] == pytest.approx(centre, abs=1e-15)
                desired_trajectory(model, 2.0, 0.001)


def test_too_many_redraws_is_an_error_before_any_run():
    # A valve out of reach for every draw (the nominal itself is unreachable).
    with pytest.raises(ValueError, match=r"^--ranges .*200 draws in a row for draw 0"):
        _draws(1, overrides=[("geometry.valve_centre", [3.0, 0.0])], scenarios=("paper",))


def test_every_allocator_gets_the_same_draw():
    draws = _draws(3)
    tasks = study_bench.study_tasks(draws, ["fixed", "taguchi", "qp"], params=None, duration=2.0)
    assert len(tasks) == 9
    for d in draws:
        mine = [t for t in tasks if t.draw == d.index]
        assert [t.allocator for t in mine] == ["fixed", "taguchi", "qp"]
        assert all(t.overrides == d.overrides and t.seed == d.plant_seed for t in mine)
    assert tasks[0].overrides != tasks[3].overrides


# --- claims and sensitivities on known runs ---------------------------------------------

def _summary(joint, fx=1.0, fy=1.0, mz=1.0, final=0.1, worst=1.0, J=10.0):
    tau = dict(zip(study_stats.JOINTS, joint, strict=True)) | {"Fx": fx, "Fy": fy, "Mz": mz}
    return {"max_abs_tau": tau, "final_valve_error_deg": final, "max_valve_error_deg": worst,
            "joint_torque_sq_sum": J}


def _run(summary=None, diverged=False, weights=None):
    record = {"diverged": diverged, "summary": None if diverged else summary,
              "weights_vary": weights is not None, "weights_low": None, "weights_high": None,
              "weights_ratio": None}
    if weights is not None:
        record.update(weights_low=weights[0], weights_high=weights[1],
                      weights_ratio=weights[1] / weights[0])
    return record


def _rows(runs, scenarios):
    settings = {**study_draws.study_settings(), "w_fixed": [100.0, 1140.0]}
    rows = study_stats.evaluate(study_stats.make_claims(settings), list(runs), runs, scenarios)
    return {(row["key"], row["allocator"]): row for row in rows}


def test_claims_on_known_runs():
    ones = [1.0] * 6
    runs = {
        "fixed": [_run(_summary(ones, final=-0.2, J=10.0)), _run(_summary(ones, J=10.0)),
                  _run(_summary(ones, J=10.0)), _run(diverged=True)],
        "taguchi": [_run(_summary([0.5] * 6, fx=2.0, final=0.05, worst=0.5, J=6.0),
                         weights=(0.78125, 19477.0)),
                    _run(_summary([0.5, 0.5, 0.5, 0.5, 1.2, 0.5], fy=2.0, final=0.11, J=8.0),
                         weights=(0.55, 29217.0)),
                    _run(diverged=True), _run(_summary(ones), weights=(50.0, 1000.0))],
        "qp": [_run(_summary([0.1] * 6, J=5.0)), _run(_summary(ones, J=6.0)),
               _run(_summary(ones, J=1.0)), _run(_summary(ones, J=1.0))],
    }
    rows = _rows(runs, ["paper", "rusty", "paper", "clean"])
    done = rows[("completes", "taguchi")]
    assert (done["n"], done["holds"], done["diverged"]) == (4, 3, 1)
    assert done["ci"] == pytest.approx(list(study_stats.wilson(3, 4)))
    w1 = rows[("table9.W1", "taguchi")]  # two pairs judged: draw 2 (taguchi) and 3 (fixed) diverged
    assert (w1["n"], w1["holds"], w1["diverged"], w1["diverged_fixed"]) == (2, 2, 1, 1)
    assert w1["median"] == pytest.approx(-50.0) and w1["median_diff"] == pytest.approx(-0.5)
    assert w1["holds_per_draw"] == [True, True, None, None]
    every = rows[("table9.all", "taguchi")]  # C2 rose in draw 1: the worst joint +20 %
    assert every["holds_per_draw"][:2] == [True, False]
    assert every["values"][:2] == pytest.approx([-50.0, 20.0])
    assert rows[("table10.Fx", "taguchi")]["holds_per_draw"][:2] == [True, False]
    assert rows[("table10.Fy", "taguchi")]["diffs"][:2] == pytest.approx([0.0, 1.0])
    final = rows[("table8.lower", "taguchi")]  # |0.05| vs |-0.2|: -75 %; 0.11 vs 0.1: +10 %
    assert final["values"][:2] == pytest.approx([-75.0, 10.0])
    assert rows[("table8.about", "taguchi")]["holds_per_draw"][:2] == [True, False]
    assert rows[("table7.worst", "taguchi")]["holds_per_draw"][:2] == [True, False]
    reached = rows[("objective.reached", "taguchi")]  # (10-6)/(10-5) = 80 %, (10-8)/(10-6) = 50 %
    assert reached["values"][:2] == pytest.approx([80.0, 50.0]) and reached["holds"] == 0
    assert rows[("objective.exact", "taguchi")]["values"][:2] == pytest.approx([20.0, 100 / 3])
    assert ("objective.reached", "qp") not in rows and ("table9.W1", "fixed") not in rows
    low, high = rows[("table11.min", "taguchi")], rows[("table11.max", "taguchi")]
    assert low["holds_per_draw"] == [True, False, None, False]
    assert high["holds_per_draw"] == [True, False, None, False]
    leave = rows[("table11.leave", "taguchi")]
    assert leave["holds_per_draw"] == [True, True, None, True]  # 50 < 100
    assert ("table11.min", "qp") not in rows  # qp reports no weights
    assert w1["by_scenario"] == {"paper": [1, 1], "rusty": [1, 1]}


def test_about_75_band_edges():
    runs = {"fixed": [_run(_summary([1.0] * 6, final=1.0))] * 4,
            "taguchi": [_run(_summary([1.0] * 6, final=f)) for f in (0.5, 0.0, 0.49, 0.51)]}
    row = _rows(runs, ["paper"] * 4)[("table8.about", "taguchi")]
    assert row["holds_per_draw"] == [True, True, True, False]  # -50, -100, -51 in; -49 out


def test_sensitivity_ranks_the_parameter_the_outcome_depends_on():
    rng = np.random.default_rng(3)
    x, noise = rng.uniform(size=60), rng.uniform(size=(3, 60))
    row = {"key": "k", "allocator": "a", "claim": "c", "sensitivity": True,
           "values": list(np.exp(3 * x) + 0.1 * noise[0])}
    result = study_stats.sensitivities([row], {"p.noise1": noise[1], "p.x": x,
                                               "p.noise2": noise[2]})["k | a"]
    name, rho, p = result["parameters"][0]
    assert name == "p.x" and rho > 0.95 and p < 1e-10 and result["tests"] == 3
    assert all(abs(r) < 0.4 for _, r, _ in result["parameters"][1:])
    flipped = study_stats.sensitivities([{**row, "values": [-v for v in row["values"]]}],
                                        {"p.x": x})["k | a"]
    assert flipped["parameters"][0][1] == pytest.approx(-rho)


# --- closed-loop runs -----------------------------------------------------------------------

def _strip(value):
    """A report without wall-clock figures (and the figure paths)."""
    if isinstance(value, dict):
        return {key: _strip(item) for key, item in value.items()
                if key not in (*TIMING_KEYS, "task_wall_s", "task_cpu_s", "pool", "timing",
                               "plots")}
    if isinstance(value, list):
        return [_strip(item) for item in value]
    return value


def _tiny(**options):
    return study_bench.run_study(["fixed", "taguchi"], ["paper", "rusty_current"], runs=2,
                                 seed=4, turn_deg=5.0, duration=2.0, progress=False, **options)


def test_same_seed_same_results_one_worker_process_pool_and_dask():
    distributed = pytest.importorskip("dask.distributed")
    one = _tiny(workers=1)
    pool = _tiny(workers=2)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        dask = _tiny(scheduler=cluster.scheduler_address)
    assert one["pool"]["workers"] == 1 and pool["pool"]["workers"] == 2
    assert dask["pool"]["scheduler"] is not None
    reference = json.dumps(_strip(one), sort_keys=True, default=str)
    assert json.dumps(_strip(pool), sort_keys=True, default=str) == reference
    assert json.dumps(_strip(dask), sort_keys=True, default=str) == reference
    runs = one["runs"]
    assert len(runs) == 4 and not any(run["diverged"] for run in runs.values())
    # Not trivially equal: the two draws differ, and so do their runs.
    first, second = (runs[f"0000{i} fixed"] for i in (0, 1))
    assert first["values"] != second["values"]
    assert first["summary"]["max_abs_tau"] != second["summary"]["max_abs_tau"]
    assert runs["00000 fixed"]["values"] == runs["00000 taguchi"]["values"]


def test_a_diverged_loop_is_reported_not_dropped(tmp_path, capsys):
    # An angle limit of 1e-5 deg: every run diverges at once.
    code = main(["study", "--runs", "2", *TINY, "--allocators", "fixed,taguchi", "--workers", "1",
                 "--set", "simulation.diverged_angle_deg=1e-5",
                 "--json", str(tmp_path / "d.json"), "--csv", str(tmp_path / "d.csv")])
    out, err = capsys.readouterr()
    assert code == 0, err
    report = json.loads((tmp_path / "d.json").read_text())
    assert len(report["runs"]) == 4
    for run in report["runs"].values():
        assert run["diverged"] and "run diverged at t = " in run["divergence"]
        assert run["summary"] is None and run["values"]
    done = report["claims"]["completes | taguchi"]
    assert (done["n"], done["holds"], done["diverged"]) == (2, 0, 2)
    pair = report["claims"]["table9.W1 | taguchi"]
    assert (pair["n"], pair["diverged"], pair["diverged_fixed"]) == (0, 2, 2)
    assert "diverged runs: fixed 2, taguchi 2" in out
    assert "closed loop completes (no divergence)" in out and "0.0 %" in out
    assert (tmp_path / "d.csv").read_text().count("divergence") >= 1


def test_cli_writes_every_draw_and_run_and_the_figures(tmp_path, capsys):
    plots = tmp_path / "figures"
    code = main(["study", "--runs", "2", *TINY, "--allocators", "taguchi,qp", "--workers", "1",
                 "--seed", "7", "--plots", str(plots), "--json", str(tmp_path / "s.json"),
                 "--csv", str(tmp_path / "s.csv")])
    out, err = capsys.readouterr()
    assert code == 0, err
    report = json.loads((tmp_path / "s.json").read_text())
    assert report["study"]["allocators"] == ["fixed", "taguchi", "qp"]  # fixed added, first
    assert report["config"]["seed"] == 7 and len(report["draws"]) == 2
    assert len(report["runs"]) == 6
    for run in report["runs"].values():
        assert set(run["values"]) == set(report["ranges"])
        assert run["summary"]["n_steps"] == 2001
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert sum(line.startswith("runs,") for line in rows) == 6
    assert sum(line.startswith("draws,") for line in rows) == 2
    assert "Table 9: max |W1| lower" in out and "-53 %" in out and "Table 11" in out
    assert "which parameters matter" in out and "by scenario" in out
    names = sorted(path.name for path in plots.iterdir())
    assert names == sorted(name for name, _, _ in study_plots_figures())
    assert all((plots / name).stat().st_size > 10_000 for name in names)
    # --reanalyse: the same tables from the JSON alone, no runs.
    assert main(["study", "--reanalyse", str(tmp_path / "s.json"),
                 "--json", str(tmp_path / "r.json")]) == 0
    again, err = capsys.readouterr()
    redone = json.loads((tmp_path / "r.json").read_text())
    assert redone["claims"] == report["claims"] and redone["runs"] == report["runs"]
    assert f"reanalysed from {tmp_path / 's.json'}" in again
    assert again.split("\nwhich")[0] == out.split("\nwhich")[0]


def study_plots_figures():
    from benchmarks.study_plots import FIGURES

    return FIGURES


# --- bad input at the command line ------------------------------------------------------

def _cli(*argv):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([*COMMAND, "study", *argv], capture_output=True, text=True,
                          timeout=60, cwd=ROOT, env={**os.environ, "PYTHONWARNINGS": "default"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return done, wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


BAD_INPUT = [
    (["--runs", "0"], "argument --runs: must be >= 1, got 0"),
    (["--runs", "2.5"], "argument --runs: expected an integer, got '2.5'"),
    (["--runs", "many"], "argument --runs: expected an integer"),
    (["--seed", "-1"], "argument --seed: must be >= 0"),
    (["--allocators", "fixed,nope"], "--allocators: unknown allocator(s) nope"),
    (["--scenarios", "moon"], "--scenarios: unknown scenario(s) moon"),
    (["--ranges", "/nonexistent/ranges.toml"], "--ranges /nonexistent/ranges.toml: cannot read"),
    (["--ranges", "RANGES"], "leaves it invalid: "),
    (["--turn-deg", "1"], "--turn-deg: "),
    (["--duration", "10"], "--duration 10 s is shorter than the longest valve turn"),
    (["--reanalyse", "/nonexistent/study.json"], "--reanalyse: cannot read"),
]


def _bad_ranges(tmp_path, argv):
    bad = tmp_path / "bad.toml"
    bad.write_text('[ranges."vehicle.mass"]\nrelative = 1.2\nreason = "too wide"\n')
    return [str(bad) if item == "RANGES" else item for item in argv]


@pytest.mark.parametrize(("argv", "message"), BAD_INPUT)
def test_bad_input_one_line_exit_2_before_any_run(tmp_path, capsys, monkeypatch, argv,
                                                   message):
    def no_runs(*args, **kwargs):
        raise AssertionError("a run started")

    monkeypatch.setattr(study_bench, "run_tasks", no_runs)
    monkeypatch.setattr(study_bench, "make_draws", no_runs)
    code = main(["study", *_bad_ranges(tmp_path, argv)])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, err
    assert message in lines[0] and "Traceback" not in err


@pytest.mark.parametrize(("argv", "message"), [BAD_INPUT[0], BAD_INPUT[4], BAD_INPUT[7]])
def test_bad_input_at_the_console_is_one_line_exit_2(tmp_path, argv, message):
    # How fast is the benchmarks' business (a timed assertion here failed under load at
    # 1.02 s): the in-process test above proves no run starts before the error.
    argv = _bad_ranges(tmp_path, argv)
    done, wall, cpu = _cli(*argv)
    assert done.returncode == 2, done.stderr
    assert done.stdout == "" and "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert lines[0].startswith("uvms-bench study: error:")
    print(f"study {' '.join(argv)}: {wall:.2f} s wall, {cpu:.2f} s CPU")
