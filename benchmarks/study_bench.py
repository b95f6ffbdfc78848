"""``uvms-bench study``: how robust the paper's claims are, a seeded Monte Carlo study.

Each of ``--runs`` draws is a plausible robot, plant and scenario: every perturbed
parameter of the range file (``benchmarks/data/study.toml``: the [chosen] geometry,
inertia, drag, friction and the plant error magnitudes, each with its range and the
reason for it; default +-20 %) drawn uniformly around its value, one of the
``--scenarios`` (plant variants of ``bench.toml``) and the plant's error seed. Draws
that make an arm singular or the valve path unreachable are redrawn and counted. Every
allocator turns the valve on the same draw (paired), in the closed loop of
``models.simulate``: ``fixed`` (wpi with W_fixed, the baseline of every claim),
``taguchi`` (the paper's method), ``qp`` (the exact optimum of the same objective) and,
when available, the real-time baselines ``cgi`` and ``wls``.

One row per claim of the paper and allocator: the share of draws where it holds (with
a 95 % Wilson interval), the median and interquartile range of the change in % (Table
9: every joint's maximum torque lower than with ``fixed``; Table 10: the vehicle's
maximum |Fx|, |Fy|, |Mz| higher; Table 8: the final valve-angle error lower, and by
about 75 %; Table 7: the largest valve error over the run lower; Table 11: the
weights' range), beside the paper's figure; the objective ``J`` (the integral of the
squared joint torques) against ``fixed``'s and ``qp``'s: how much of the possible
improvement each method reaches. Then, per claim, the drawn parameters whose values
rank-correlate most with the outcome (Spearman), and the shares by scenario.

A run whose closed loop diverges is counted in the row "closed loop completes" and in
each row's ``diverged`` column, and kept in the JSON with its message. Draw ``i`` of
seed ``s`` is the same whatever ``--runs``, ``--workers`` or ``--scheduler``: the
results (wall times aside) depend only on the seed, the ranges and the options.
``--turn-deg`` (with a shorter ``--duration``) is the study's shorter turn, for quick
studies; the default is the paper's 90 deg turn in 60 s.
"""

from __future__ import annotations

import argparse
import math
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from time import perf_counter, process_time
from typing import Any

import numpy as np

from .options import (
    FIXED,
    add_sweep_arguments,
    allocator_names,
    positive_float,
    positive_int,
    scenario_names,
    scenario_overrides,
)
from .study_draws import Draw, draw_robot, features, load_ranges, study_settings
from .study_stats import JOINTS, evaluate, make_claims, sensitivities
from .sweep import run_tasks
from .valve_bench import warm_up

TIMING_KEYS = ("wall_time_s", "allocator_time_s", "alloc_time_median_s",
               "alloc_time_search_median_s", "alloc_time_max_s")
"""Summary keys that are wall-clock measurements (they differ between identical runs)."""
HEADLINE = ("table9.all", "table10.Fx", "table10.Fy", "table10.Mz", "table8.lower",
            "table7.worst", "objective.reached")
"""The claims of the sensitivity and scenario tables in the terminal (the JSON has all)."""


@dataclass(frozen=True)
class StudyTask:
    """One closed-loop run: draw ``draw`` with ``allocator``."""

    draw: int
    allocator: str
    params: str | None
    overrides: dict[str, Any]
    seed: int
    duration: float


def study_task(task: StudyTask) -> dict[str, Any]:
    """Run one valve turn of the study (a sweep task).

    Returns
    -------
    dict
        ``diverged`` and ``divergence`` (the message, or None); ``summary``
        (:func:`models.simulate`'s, None when diverged); the weights each allocation
        applied, when the allocator reports them: ``weights_min`` / ``weights_max`` per
        weight over the run, ``weights_low`` / ``weights_high`` (over all), their
        ``weights_ratio`` and ``weights_vary`` (some weight changed during the run);
        ``task_wall_s``.
    """
    from models import ConfigurationError, DivergenceError, simulate

    start, cpu = perf_counter(), process_time()
    record: dict[str, Any] = {"diverged": False, "divergence": None, "summary": None,
                              "weights_min": None, "weights_max": None, "weights_low": None,
                              "weights_high": None, "weights_ratio": None,
                              "weights_vary": False}
    try:
        result = simulate(task.allocator, duration=task.duration, seed=task.seed,
                          params=task.params, overrides=task.overrides)
    except (DivergenceError, ConfigurationError) as exc:
        # The plant left the workspace or the limits (DivergenceError), or the
        # controller's kinematics refused what it measured (an arm singular or out of
        # reach in the nominal model): the closed loop failed either way.
        record.update(diverged=True, divergence=f"{type(exc).__name__}: "
                                                f"{str(exc).splitlines()[0]}")
    else:
        record["summary"] = dict(result.summary)
        weights = result.weights
        if weights is not None and np.isfinite(weights).all():
            low, high = weights.min(axis=0), weights.max(axis=0)
            record.update(weights_min=low.tolist(), weights_max=high.tolist(),
                          weights_low=float(low.min()), weights_high=float(high.max()),
                          weights_ratio=float(high.max() / low.min()) if low.min() > 0
                          else float("inf"),
                          weights_vary=bool(np.any(high > low)))
    record["task_wall_s"] = perf_counter() - start
    record["task_cpu_s"] = process_time() - cpu
    return record


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uvms-bench study``."""
    s = study_settings()["study"]
    parser.add_argument("--runs", type=positive_int, default=s["runs"],
                        help=f"draws (robots x plants x scenarios), each run by every "
                             f"allocator (default {s['runs']}: about 3-4 minutes on 2 cores "
                             "with the default allocators)")
    parser.add_argument("--seed", type=non_negative_int, default=s["seed"],
                        help=f"the study's seed (default {s['seed']}); draw i is the same "
                             "whatever --runs")
    parser.add_argument("--allocators", default=None,
                        help=f"comma-separated allocators (default "
                             f"{','.join(s['allocators'])}, those available; 'fixed', the "
                             "baseline of every claim, always runs)")
    parser.add_argument("--scenarios", default=None,
                        help=f"the plant scenarios a draw picks from, uniformly (default "
                             f"{','.join(s['scenarios'])}; see benchmarks/data/bench.toml)")
    parser.add_argument("--ranges", default=None, metavar="TOML",
                        help="range file: which parameters are drawn, how far, and why "
                             "(default benchmarks/data/study.toml)")
    parser.add_argument("--duration", type=positive_float, default=s["duration_s"],
                        help=f"run length, s (default {s['duration_s']:g}, the paper's)")
    parser.add_argument("--turn-deg", type=positive_float, default=None,
                        help="the study's shorter turn: a valve turn of this many degrees "
                             "instead of the paper's 90 (with a shorter --duration: "
                             "e.g. --turn-deg 45 --duration 30)")
    parser.add_argument("--plots", default=None, metavar="DIR",
                        help="write the figures (each claim's distribution per allocator, "
                             "the paper's value marked) to this directory")
    parser.add_argument("--reanalyse", default=None, metavar="JSON",
                        help="no runs: recompute the tables, sensitivities and figures from "
                             "the --json of an earlier study")
    add_sweep_arguments(parser)


def study_allocators(text: str | None) -> list[str]:
    """The study's allocators, ``fixed`` first (added when missing); the default keeps
    those of ``data/study.toml`` that are available here."""
    from allocation import available_allocators

    default = None
    if text is None:
        known = {FIXED, *available_allocators()}
        default = [name for name in study_settings()["study"]["allocators"] if name in known]
    names = allocator_names(text, default=default)
    return [FIXED, *(name for name in names if name != FIXED)]


def base_parameters(params: str | None, overrides: Sequence[tuple[str, Any]],
                    turn_deg: float | None):
    """The study's base parameter set (``--params``, ``--set``, ``--turn-deg``), checked."""
    from models import ParameterError, load_params

    try:
        p = load_params(params)
    except ParameterError as exc:
        raise ValueError(f"--params: {exc}") from None
    try:
        p = p.with_overrides(dict(overrides))
    except ParameterError as exc:
        raise ValueError(f"--set: {exc}") from None
    if turn_deg is not None:
        try:
            p = p.with_overrides({"trajectory.turn_deg": float(turn_deg)})
        except ParameterError as exc:
            raise ValueError(f"--turn-deg: {exc}") from None
    return p


def extra_overrides(overrides: Sequence[tuple[str, Any]], turn_deg: float | None) -> list:
    """``--set`` and ``--turn-deg`` as dotted overrides applied after every scenario's."""
    extra = list(overrides)
    if turn_deg is not None:
        extra.append(("trajectory.turn_deg", float(turn_deg)))
    return extra


def prepare(names: Sequence[str], scenarios: Sequence[str], *, ranges: str | None = None,
            params: str | None = None, overrides: Sequence[tuple[str, Any]] = (),
            turn_deg: float | None = None, duration: float = 60.0):
    """Every check of the study's input, before any draw or run.

    Returns
    -------
    base, scenario_map, ranges
        The base parameters, scenario -> its dotted overrides (``--set`` after them),
        the validated :class:`~benchmarks.study_draws.Ranges`.
    """
    base = base_parameters(params, overrides, turn_deg)
    extra = extra_overrides(overrides, turn_deg)
    scenario_map = {name: scenario_overrides(name, extra) for name in scenarios}
    checked = load_ranges(ranges, base, scenario_map, duration)
    return base, scenario_map, checked


def make_draws(runs: int, seed: int, ranges, base, scenarios: Sequence[str],
               scenario_map: Mapping[str, Mapping[str, Any]], duration: float,
               progress: bool = False) -> list[Draw]:
    """Draws ``0 .. runs-1`` of a study seeded ``seed`` (:func:`study_draws.draw_robot`)."""
    from tqdm import tqdm

    max_redraws = int(study_settings()["study"]["max_redraws"])
    return [draw_robot(i, seed, ranges, base, scenarios, scenario_map, duration, max_redraws)
            for i in tqdm(range(runs), desc="drawing robots", disable=not progress,
                          leave=False, unit="draw", dynamic_ncols=True)]


def study_tasks(draws: Sequence[Draw], names: Sequence[str], *, params: str | None,
                duration: float) -> list[StudyTask]:
    """Draw by draw, every allocator on the same overrides and plant seed (paired)."""
    return [StudyTask(d.index, name, params, dict(d.overrides), d.plant_seed, float(duration))
            for d in draws for name in names]


def run_study(names: Sequence[str], scenarios: Sequence[str], *, runs: int, seed: int = 0,
              ranges: str | None = None, params: str | None = None,
              overrides: Sequence[tuple[str, Any]] = (), duration: float = 60.0,
              turn_deg: float | None = None, plots: str | None = None,
              workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Check the input, draw, run every allocator on every draw, evaluate the claims.

    Returns
    -------
    dict
        The JSON-able report: ``study`` (the settings), ``ranges`` and ``held`` (the range
        file), ``redraws``, ``draws`` (every draw: scenario, plant seed, drawn values,
        the plant's realised errors, the rejected draws' reasons), ``runs`` (every run:
        its draw, values and summary, or its divergence), ``claims`` (one row per claim and
        allocator: :func:`study_stats.evaluate`), ``sensitivity``
        (:func:`study_stats.sensitivities`), ``pool``, ``timing``, and ``plots``.
    """
    start = perf_counter()
    base, scenario_map, checked = prepare(names, scenarios, ranges=ranges, params=params,
                                          overrides=overrides, turn_deg=turn_deg,
                                          duration=duration)
    draws = make_draws(runs, seed, checked, base, scenarios, scenario_map, duration, progress)
    drawn = perf_counter()
    load = _load_average()
    tasks = study_tasks(draws, names, params=params, duration=duration)
    results = run_tasks(study_task, tasks, workers=workers, scheduler=scheduler,
                        description="study runs", progress=progress,
                        warm=(warm_up, tuple(names)))
    ran = perf_counter()
    report: dict[str, Any] = {
        "study": {"runs": runs, "seed": seed, "allocators": list(names),
                  "scenarios": list(scenarios), "duration_s": float(duration),
                  "turn_deg": float(base["trajectory.turn_deg"]),
                  "ranges_file": checked.source, "parameters": len(checked.ranges),
                  "numbers_per_draw": checked.elements(), "params": params,
                  "overrides": [list(item) for item in overrides],
                  "w_fixed": list(base["paper.w_fixed"])},
        "ranges": {key: r.to_dict() for key, r in checked.ranges.items()},
        "held": dict(checked.held),
        "redraws": redraw_summary(draws),
        "draws": {f"{d.index:05d}": d.to_dict() for d in draws},
        "runs": {f"{task.draw:05d} {task.allocator}": {
            "draw": task.draw, "allocator": task.allocator,
            "scenario": draws[task.draw].scenario, "plant_seed": task.seed,
            "values": draws[task.draw].values, **result}
            for task, result in zip(tasks, results, strict=True)},
    }
    analyse(report)
    report["pool"] = pool_figures(results, ran - drawn, workers, scheduler, load)
    report["timing"] = {"draws_s": drawn - start, "runs_s": ran - drawn,
                        "total_s": perf_counter() - start}
    if plots is not None:
        from .study_plots import study_figures

        report["plots"] = study_figures(report, plots)
    return report


def analyse(report: dict[str, Any]) -> dict[str, Any]:
    """The claims, sensitivities and scenario counts of a report's ``draws`` and ``runs``
    (in place; also what ``--reanalyse`` recomputes from a study's JSON)."""
    study = report["study"]
    names = list(study["allocators"])
    draws = [report["draws"][key] for key in sorted(report["draws"])]
    runs_by_name: dict[str, list[dict[str, Any]]] = {name: [None] * len(draws)
                                                     for name in names}
    for run in report["runs"].values():
        runs_by_name[run["allocator"]][run["draw"]] = run
    missing = [f"{name} {i}" for name, runs in runs_by_name.items()
               for i, run in enumerate(runs) if run is None]
    if missing:
        raise ValueError(f"--reanalyse: runs missing for {', '.join(missing[:3])}")
    settings = study_settings()
    study["claims_settings"], study["paper"] = settings["claims"], settings["paper"]
    claims = make_claims({**settings, "w_fixed": study["w_fixed"]})
    scenario_of = [d["scenario"] for d in draws]
    rows = evaluate(claims, names, runs_by_name, scenario_of)
    report["claims"] = {f"{row['key']} | {row['allocator']}": row for row in rows}
    report["sensitivity"] = sensitivities(rows, features(draws))
    report["scenario_counts"] = dict(Counter(scenario_of))
    return report


def reanalyse(path: str, plots: str | None = None) -> dict[str, Any]:
    """A study's report recomputed from its JSON (``--json`` of an earlier run): the
    claims and sensitivities by today's definitions and ``data/study.toml``."""
    import json

    try:
        with open(path) as stream:
            saved = json.load(stream)
        report = {key: saved[key] for key in ("study", "ranges", "held", "redraws", "draws",
                                              "runs")}
        report["study"].setdefault("w_fixed", None)
        if report["study"]["w_fixed"] is None:
            from models import load_params

            report["study"]["w_fixed"] = list(load_params(report["study"]["params"])
                                              ["paper.w_fixed"])
        for key in ("pool", "timing"):
            if key in saved:
                report[key] = saved[key]
    except OSError as exc:
        raise ValueError(f"--reanalyse: cannot read {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"--reanalyse: {path} is not the JSON of a study ({exc!r})") from None
    report["reanalysed"] = path
    analyse(report)
    if plots is not None:
        from .study_plots import study_figures

        report["plots"] = study_figures(report, plots)
    return report


def _load_average() -> float | None:
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None


def pool_figures(results: Sequence[Mapping[str, Any]], wall: float, workers: int | None,
                 scheduler: str | None, load_before: float | None = None) -> dict[str, Any]:
    """The runs' parallel figures: their own CPU and wall times summed against the runs'
    phase wall time; ``speedup`` = CPU summed / wall (what one idle core would have
    taken over what the pool took), ``per_worker`` that over the worker count (None on
    a Dask cluster). The serial reference is ``--workers 1``."""
    from .sweep import default_workers

    n = None if scheduler is not None else min(default_workers() if workers is None
                                                else workers, max(len(results), 1))
    cpu = float(sum(r["task_cpu_s"] for r in results))
    own = float(sum(r["task_wall_s"] for r in results))
    speedup = cpu / wall if wall > 0 else float("nan")
    return {"tasks": len(results), "workers": n, "scheduler": scheduler, "wall_s": wall,
            "tasks_cpu_s": cpu, "tasks_wall_s": own, "speedup": speedup,
            "per_worker": speedup / n if n else None, "load_before": load_before,
            "cpus": os.cpu_count()}


def print_pool(pool: Mapping[str, Any]) -> None:
    """One line: the runs' wall time, their own CPU time, the speed-up."""
    where = (f"the Dask cluster at {pool['scheduler']}" if pool["scheduler"] is not None
             else "this process" if pool["workers"] == 1
             else f"{pool['workers']} worker processes")
    load = "" if pool["load_before"] is None else f", load {pool['load_before']:.1f} before"
    line = (f"runs: {pool['tasks']} on {where}: {pool['wall_s']:.1f} s wall, the runs' own CPU "
            f"{pool['tasks_cpu_s']:.1f} s (wall {pool['tasks_wall_s']:.1f} s): speed-up "
            f"{pool['speedup']:.2f}")
    if pool["per_worker"] is not None and pool["workers"] > 1:
        line += f" = {pool['per_worker']:.2f} per worker"
    print(line + f" ({pool['cpus']} CPUs{load})")


def redraw_summary(draws: Sequence[Draw]) -> dict[str, Any]:
    """How many draws were rejected, and why (by error type)."""
    reasons = Counter(reason.split(":", 1)[0] for d in draws for reason in d.rejected)
    return {"total": sum(d.redraws for d in draws), "kept": len(draws),
            "by_reason": dict(reasons), "per_draw": [d.redraws for d in draws]}


def _number(value: float | None, measure: str) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    if measure == "value" or measure == "largest / smallest":
        return f"{value:.4g}"
    return f"{value:+.1f}"


def claims_table(report: Mapping[str, Any]) -> str:
    """The terminal table of the claims."""
    from .report import format_table

    rows = []
    for row in report["claims"].values():
        lo, hi = row["ci"]
        share = "-" if not row["n"] else f"{100 * row['share']:.1f} %"
        ci = "-" if not row["n"] else f"[{100 * lo:.1f}, {100 * hi:.1f}]"
        measure = row["measure"]
        median = _number(row["median"], measure)
        iqr = ("-" if median == "-" else
               f"[{_number(row['q25'], measure)}, {_number(row['q75'], measure)}]")
        diverged = (f"{row['diverged']}" if row["diverged_fixed"] is None
                    else f"{row['diverged']}/{row['diverged_fixed']}")
        diff = ("-" if row["median_diff"] is None or not math.isfinite(row["median_diff"])
                else f"{row['median_diff']:+.3g} {row['diff_unit']}")
        label = row["claim"] if row["table"] == "-" else f"{row['table']}: {row['claim']}"
        rows.append([label, row["paper"], row["allocator"], row["n"], diverged, share, ci,
                     median, iqr, measure, diff])
    return format_table(["claim", "paper", "allocator", "n", "diverged", "holds", "95 % CI",
                         "median", "IQR", "of", "median diff"], rows)


def sensitivity_table(report: Mapping[str, Any], top: int,
                      claims: Sequence[str] = HEADLINE) -> str:
    """Per headline claim and allocator, the ``top`` parameters by ``|rho|`` (``*``:
    significant after Bonferroni over the parameters, p < 0.05 / tests)."""
    from .report import format_table

    rows = []
    for key in claims:
        for entry_key, entry in report["sensitivity"].items():
            if entry_key.split(" | ")[0] != key:
                continue
            cells = []
            for name, rho, p in entry["parameters"][:top]:
                star = "*" if p < 0.05 / max(entry["tests"], 1) else ""
                cells.append(f"{name} {rho:+.2f}{star}")
            cells += [""] * (top - len(cells))
            rows.append([entry["claim"], entry["allocator"], entry["n"], *cells])
    return format_table(["claim (measure)", "allocator", "n",
                         *(f"parameter {i + 1} (rho)" for i in range(top))], rows)


def scenario_table(report: Mapping[str, Any], claims: Sequence[str] = HEADLINE) -> str:
    """Per headline claim and allocator, the share where it holds in each scenario."""
    from .report import format_table

    scenarios = report["study"]["scenarios"]
    rows = []
    for key in claims:
        for row in report["claims"].values():
            if row["key"] != key:
                continue
            cells = []
            for scenario in scenarios:
                k, n = row["by_scenario"].get(scenario, [0, 0])
                cells.append(f"{100 * k / n:.0f} % of {n}" if n else "-")
            rows.append([row["claim"], row["allocator"], *cells])
    return format_table(["claim", "allocator", *scenarios], rows)


def print_study(report: Mapping[str, Any]) -> None:
    """The study's tables."""
    study = report["study"]
    counts = report["scenario_counts"]
    print(f"study: {study['runs']} draws (seed {study['seed']}) x {len(study['allocators'])} "
          f"allocators ({', '.join(study['allocators'])}), {study['duration_s']:g} s runs, "
          f"{study['turn_deg']:g} deg turn")
    print(f"ranges: {study['ranges_file']} ({study['parameters']} parameters, "
          f"{study['numbers_per_draw']} numbers per draw); scenarios drawn: "
          + ", ".join(f"{name} {counts.get(name, 0)}" for name in study["scenarios"]))
    redraws = report["redraws"]
    why = ", ".join(f"{reason} {count}" for reason, count in redraws["by_reason"].items())
    print(f"redrawn: {redraws['total']} draws rejected ({why or 'none'}) for "
          f"{redraws['kept']} kept")
    diverged = {name: sum(1 for run in report["runs"].values()
                          if run["allocator"] == name and run["diverged"])
                for name in study["allocators"]}
    print("diverged runs: " + ", ".join(f"{name} {count}" for name, count in diverged.items()))
    print("\nthe paper's claims against fixed (holds: share of the n draws judged, with its "
          "95 % Wilson interval; median and IQR of the measure 'of'; diverged: this "
          "allocator's / fixed's diverged runs, never judged)")
    print(claims_table(report))
    top = int(study["claims_settings"]["top_parameters"])
    print("\nwhich parameters matter: Spearman rank correlation of each drawn parameter with "
          "the claim's measure (* significant after Bonferroni; all in the JSON)")
    print(sensitivity_table(report, top))
    print("\nshare of draws where the claim holds, by scenario")
    print(scenario_table(report))
    if "reanalysed" in report:
        print(f"\nreanalysed from {report['reanalysed']} (no runs)")
    if "timing" in report:
        timing = report["timing"]
        print(f"\nwall time {timing['total_s']:.1f} s: drawing {timing['draws_s']:.1f} s, "
              f"runs {timing['runs_s']:.1f} s")
    if "pool" in report:
        print_pool(report["pool"])


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``uvms-bench study``: print the tables, return the JSON-able results."""
    if args.reanalyse is not None:
        report = reanalyse(args.reanalyse, args.plots)
        print_study(report)
        for path in report.get("plots", []):
            print(f"wrote {path}")
        return report
    names = study_allocators(args.allocators)
    scenarios = scenario_names(args.scenarios, study_settings()["study"]["scenarios"])
    report = run_study(names, scenarios, runs=args.runs, seed=args.seed, ranges=args.ranges,
                       params=args.params, overrides=args.overrides, duration=args.duration,
                       turn_deg=args.turn_deg, plots=args.plots, workers=args.workers,
                       scheduler=args.scheduler, progress=args.progress)
    print_study(report)
    for path in report.get("plots", []):
        print(f"wrote {path}")
    return report


__all__ = ["JOINTS", "StudyTask", "add_arguments", "run", "run_study", "study_task"]
