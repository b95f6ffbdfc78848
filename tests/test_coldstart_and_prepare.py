"""No cold start: the warm-up runs an allocator's real code for its configured size,
``prepare_for`` readies a first control step without changing results, and
``uvms-bench coldstart`` measures it in fresh processes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from allocation import available_allocators, make_allocator
from allocation.base import PREPARE_REHEARSALS, Allocator, AllocatorTags, Outcome, warm_up_problem
from benchmarks.cli import main
from models import ThrusterActuatorModel, load_params, operating_point
from models.paper import make_paper_allocator

TWELVE = np.linspace(1.0, 12.0, 12)


@pytest.mark.parametrize("make", [
    lambda: make_allocator("wpi", weights=TWELVE),
    lambda: make_allocator("cgi", weights=TWELVE),
    lambda: make_allocator("taguchi", initial_weights=TWELVE, counted=list(range(6, 12))),
    lambda: make_paper_allocator("taguchi"),
    lambda: make_paper_allocator("fixed"),
    lambda: make_allocator("nlp:ipopt", actuator_model=ThrusterActuatorModel(), dt=1e-3),
    lambda: make_allocator("qp"),
])
def test_the_warm_up_problem_fits_the_configured_allocator(make):
    # Before, every configured allocator got a 2 x 5 problem its configuration refused
    # (a swallowed ValueError): the warm-up loaded nothing and the first call paid.
    allocator = make()
    problem = warm_up_problem(allocator._warm_up_actuators())
    assert problem.m == 2 and problem.n >= 5
    for demand in (problem.b, [10.0, -10.0]):
        result = allocator.allocate(problem.with_demand(demand))
        assert np.all(np.isfinite(result.tau))


def test_warm_up_problem_has_an_active_bound_and_a_zero_cost():
    problem = warm_up_problem(12)
    assert problem.n == 12 and (problem.cost == 0.0).any()
    assert problem.upper.min() < 1.0  # the 0.25 bound the demand presses on


@pytest.mark.skipif("nlp:ipopt" not in available_allocators(), reason="IPOPT not available")
def test_prepare_for_makes_the_first_step_a_tracked_one_and_changes_no_result():
    params = load_params()
    problems = [operating_point(t=30.0 + 1e-3 * k, params=params).problem for k in range(5)]

    def made():
        return make_allocator("nlp:ipopt", actuator_model=ThrusterActuatorModel(params),
                              dt=1e-3)

    prepared, plain = made(), made()
    before = prepared.previous_commands.copy()
    prepared.prepare_for(problems[0])
    np.testing.assert_array_equal(prepared.previous_commands, before)
    ours, theirs = [], []
    for problem in problems:
        ours.append(prepared.allocate(problem, ours[-1].tau if ours else None))
        theirs.append(plain.allocate(problem, theirs[-1].tau if theirs else None))
    assert [result.info["path"] for result in ours] == ["newton"] * 5
    assert theirs[0].info["path"] == "ipopt"
    for mine, reference in zip(ours, theirs, strict=True):
        assert mine.status is reference.status
        np.testing.assert_allclose(mine.tau, reference.tau, rtol=0, atol=1e-8)
        np.testing.assert_allclose(mine.info["commands"], reference.info["commands"],
                                   rtol=0, atol=1e-7)


def test_prepare_for_refuses_what_allocate_refuses():
    wpi = make_allocator("wpi", weights=TWELVE)
    with pytest.raises(ValueError, match="weights"):
        wpi.prepare_for(warm_up_problem(5))
    with pytest.raises(ValueError):
        wpi.prepare_for("not a problem")


def test_coldstart_runs_each_allocator_in_a_fresh_process(tmp_path, capsys):
    code = main(["coldstart", "--allocators", "wpi,fixed", "--count", "4",
                 "--json", str(tmp_path / "c.json")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "cold start" in out and "first/median" in out
    rows = json.loads((tmp_path / "c.json").read_text())["table"]
    assert [row["allocator"] for row in rows] == ["wpi", "fixed"]
    for row in rows:
        assert "error" not in row, row
        assert row["import_s"] > 0 and row["make_s"] >= 0 and row["median_us"] > 0
        assert row["ratio"] == pytest.approx(row["first_us"] / row["median_us"])
        assert sum(row["statuses"].values()) == 4


@pytest.mark.parametrize(("argv", "message"), [
    (["coldstart", "--allocators", "nope"], "--allocators: unknown allocator(s) nope"),
    (["coldstart", "--count", "1"], "--count"),
    (["coldstart", "--count", "0"], "--count"),
])
def test_coldstart_bad_input_is_one_line_exit_2(capsys, argv, message):
    assert main(argv) == 2
    _, err = capsys.readouterr()
    assert message in err and err.count("\n") == 1


class _Wrapper(Allocator):
    """An allocator answering with another's results (as a user's wrapper would)."""

    name = "test:wrapper"
    tags = AllocatorTags(exact=False, respects_bounds=False)

    def __init__(self, inner: Allocator) -> None:
        self.inner = inner

    def _solve(self, problem, warm_start):
        result = self.inner.allocate(problem, warm_start)
        return Outcome(result.tau, result.status, dict(result.info))


@pytest.mark.parametrize("name", [*available_allocators(), "paper-taguchi", "wrapped-wls",
                                  "wrapped-taguchi"])
def test_prepare_for_rehearses_the_first_problem_and_changes_no_result(name, monkeypatch):
    """``prepare_for`` has a deep copy of the allocator allocate the first problem a
    few times (warm caches and bytecode for the first real call): the calls that follow
    return bit for bit what an unprepared allocator returns, stateful allocators (the
    working set of ``wls``, the weights ``taguchi`` searches from) and a wrapper around
    them (whose inner allocator a restore of its own state would miss) included."""
    from benchmarks.problems import uvms_like_problems

    def make():
        if name == "paper-taguchi":
            return make_paper_allocator("taguchi")
        if name.startswith("wrapped-"):
            return _Wrapper(make_allocator(name.removeprefix("wrapped-")))
        return make_allocator(name)

    problems = uvms_like_problems(4, 3)
    prepared, plain = make(), make()
    calls = []
    original = type(prepared).allocate

    def counting(self, *args, **kwargs):
        calls.append((self, args[0]))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(type(prepared), "allocate", counting)
    prepared.prepare_for(problems[0])
    monkeypatch.undo()
    # nlp:ipopt builds its NLP instead (each rehearsal would be an IPOPT solve).
    expected = 0 if name.startswith("nlp:") else PREPARE_REHEARSALS
    assert len(calls) == expected
    assert all(who is not prepared and problem is problems[0] for who, problem in calls)
    previous = None
    for problem in problems:
        ours, theirs = prepared.allocate(problem, previous), plain.allocate(problem, previous)
        assert ours.status is theirs.status, (ours.info, theirs.info)
        np.testing.assert_array_equal(ours.tau, theirs.tau)
        if name in ("wls", "wrapped-wls"):
            assert ours.info.get("warm") == theirs.info.get("warm"), (ours.info, theirs.info)
        previous = theirs.tau
