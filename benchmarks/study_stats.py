"""The statistics of ``uvms-bench study``: the paper's claims per run, their shares with
Wilson intervals, medians and quartiles, and the parameters they depend on.

A claim is judged per draw on the paired runs of one allocator and ``fixed`` (the same
robot, plant and scenario), or on the allocator's own run (Table 11, the weights).
Runs that diverged are counted apart (:func:`evaluate`): a pair with a diverged run
has no value for a claim, and the row "closed loop completes" counts the divergences
per allocator, so that none is dropped silently.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

JOINTS = ("W1", "W2", "W3", "C1", "C2", "C3")
VEHICLE = ("Fx", "Fy", "Mz")
FIXED = "fixed"
EXACT = "qp"
"""The exact optimum the objective rows compare with."""


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial share ``k / n``; ``(nan, nan)`` for ``n = 0``.

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``z`` the normal
    quantile of ``(1 + confidence) / 2`` (1.95996 for 95 %).
    """
    if n <= 0:
        return (float("nan"), float("nan"))
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = k / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def change_pct(value: float, baseline: float) -> float:
    """``100 (value / baseline - 1)``; NaN when the baseline is not positive."""
    return 100.0 * (value / baseline - 1.0) if baseline > 0 else float("nan")


Summary = Mapping[str, Any]
# A paired claim: (allocator's run, fixed's run) -> (measure, absolute change, holds).
Paired = Callable[[Mapping[str, Any], Mapping[str, Any]], tuple[float, float, bool]]


@dataclass(frozen=True)
class Claim:
    """One row of the claims table.

    ``kind`` is ``paired`` (the allocator's run against ``fixed``'s), ``own`` (the
    allocator's run alone: Table 11), ``exact`` (against ``fixed`` and ``qp``: the
    objective rows) or ``completes`` (no divergence). ``measure`` names what ``median``
    and ``IQR`` are of; ``paper_value`` is the paper's figure in the unit the figures
    plot (``plot``: ``measure`` or ``diff``), None when the paper gives no number.
    """

    key: str
    table: str
    text: str
    paper: str
    kind: str
    measure: str
    function: Callable[..., tuple[float, float, bool]] | None
    paper_value: float | None = None
    diff_unit: str = ""
    plot: str = "measure"
    sensitivity: bool = True


def _max_tau(name: str) -> Callable[[Summary], float]:
    return lambda s: float(s["max_abs_tau"][name])


def _lower(get: Callable[[Summary], float]) -> Paired:
    def claim(a, f):
        va, vf = get(a), get(f)
        return change_pct(va, vf), va - vf, va < vf
    return claim


def _higher(get: Callable[[Summary], float]) -> Paired:
    def claim(a, f):
        va, vf = get(a), get(f)
        return change_pct(va, vf), va - vf, va > vf
    return claim


def _final(s: Summary) -> float:
    return abs(float(s["final_valve_error_deg"]))


def _worst(s: Summary) -> float:
    return float(s["max_valve_error_deg"])


def _objective(s: Summary) -> float:
    return float(s["joint_torque_sq_sum"])


def make_claims(settings: Mapping[str, Any]) -> list[Claim]:
    """The rows of the claims table, from ``data/study.toml``'s ``[claims]`` and ``[paper]``."""
    paper, options = settings["paper"], settings["claims"]
    joints = paper["joint_change_pct"]
    reported = [j for j in JOINTS if j in joints]
    claims = [Claim("completes", "-", "closed loop completes (no divergence)", "completes",
                    "completes", "-", None, sensitivity=False)]
    for j in JOINTS:
        figure = joints.get(j)
        claims.append(Claim(f"table9.{j}", "Table 9", f"max |{j}| lower",
                            f"{figure:+.0f} %" if figure is not None else "- (not reported)",
                            "paired", "change %", _lower(_max_tau(j)), figure, "N m"))

    def all_lower(a, f):
        changes = [change_pct(_max_tau(j)(a), _max_tau(j)(f)) for j in reported]
        holds = all(_max_tau(j)(a) < _max_tau(j)(f) for j in reported)
        return max(changes), float("nan"), holds

    claims.append(Claim("table9.all", "Table 9", f"max torque lower on every joint "
                        f"({reported[0]}..{reported[-1]}; worst joint)", "all lower", "paired",
                        "change %", all_lower, None))
    if len(reported) < len(JOINTS):
        def all_six(a, f):
            changes = [change_pct(_max_tau(j)(a), _max_tau(j)(f)) for j in JOINTS]
            return max(changes), float("nan"), all(_max_tau(j)(a) < _max_tau(j)(f)
                                                   for j in JOINTS)

        claims.append(Claim("table9.all6", "Table 9", "... and on all six (C3 too; worst joint)",
                            "-", "paired", "change %", all_six, None, sensitivity=False))
    units = {"Fx": "N", "Fy": "N", "Mz": "N m"}
    for name in VEHICLE:
        figure = paper["vehicle_change"][name]
        claims.append(Claim(f"table10.{name}", "Table 10", f"max |{name}| higher",
                            f"{figure:+g} {units[name]}", "paired", "change %",
                            _higher(_max_tau(name)), figure, units[name], plot="diff"))
    target, band = float(paper["final_error_change_pct"]), float(options["about_points"])

    def about(a, f):
        change, diff, _ = _lower(_final)(a, f)
        return change, diff, bool(target - band <= change <= target + band)

    claims += [
        Claim("table8.lower", "Table 8", "final |valve error| lower", f"{target:+.0f} %",
              "paired", "change %", _lower(_final), target, "deg"),
        Claim("table8.about", "Table 8", f"... by about {-target:.0f} % "
              f"({target - band:+.0f}..{target + band:+.0f} %)", f"{target:+.0f} %", "paired",
              "change %", about, target, "deg", sensitivity=False),
        Claim("table7.worst", "Table 7", "max |valve error| over the run lower", "lower",
              "paired", "change %", _lower(_worst), None, "deg"),
        Claim("objective.fixed", "objective", "J = int sum tau_j^2 dt lower than fixed's",
              "(Eq. 30)", "paired", "change %", _lower(_objective), None, "N^2 m^2 s"),
    ]
    share = 100.0 * float(options["improvement_share"])

    def reached(a, f, q):
        possible = _objective(f) - _objective(q)
        value = 100.0 * (_objective(f) - _objective(a)) / possible if possible > 0 \
            else float("nan")
        return value, _objective(a) - _objective(q), bool(value >= share)

    def against_exact(a, f, q):
        change = change_pct(_objective(a), _objective(q))
        return change, _objective(a) - _objective(q), bool(_objective(a) <= _objective(q))

    claims += [
        Claim("objective.reached", "objective", f"reaches >= {share:.0f} % of qp's improvement "
              "of J over fixed", "-", "exact", "% of possible", reached, 100.0, "N^2 m^2 s"),
        Claim("objective.exact", "objective", "J not above qp's (the exact optimum)", "-",
              "exact", "change % vs qp", against_exact, 0.0, "N^2 m^2 s"),
    ]
    low, high = (float(v) for v in paper["weights_range"])
    rtol = float(options["weight_rtol"])
    w_fixed = settings["w_fixed"]
    claims += [
        Claim("table11.leave", "Table 11", f"weights leave W_fixed's {min(w_fixed):g}.."
              f"{max(w_fixed):g}", "yes", "own", "largest / smallest",
              lambda r: (r["weights_ratio"], float("nan"),
                         r["weights_low"] < min(w_fixed) or r["weights_high"] > max(w_fixed)),
              None, sensitivity=False),
        Claim("table11.min", "Table 11", f"smallest weight = {low:g} (+-{100 * rtol:g} %)",
              f"{low:g}", "own", "value",
              lambda r: (r["weights_low"], float("nan"),
                         abs(r["weights_low"] / low - 1.0) <= rtol), low),
        Claim("table11.max", "Table 11", f"largest weight = {high:g} (+-{100 * rtol:g} %)",
              f"{high:g}", "own", "value",
              lambda r: (r["weights_high"], float("nan"),
                         abs(r["weights_high"] / high - 1.0) <= rtol), high),
    ]
    return claims


def _quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    finite = np.asarray([v for v in values if v is not None and math.isfinite(v)])
    if not finite.size:
        return (float("nan"),) * 3
    q25, q50, q75 = np.percentile(finite, [25, 50, 75])
    return float(q50), float(q25), float(q75)


def evaluate(claims: Sequence[Claim], allocators: Sequence[str], runs: Mapping[str, list],
             scenarios: Sequence[str], confidence: float = 0.95) -> list[dict[str, Any]]:
    """Every claim for every allocator: one row each (the table, the JSON's ``claims``).

    Parameters
    ----------
    runs : mapping
        Allocator -> per draw, the run's record (``diverged``, ``summary``,
        ``weights_low``, ``weights_high``, ``weights_ratio``, ``weights_vary``).
    scenarios : sequence of str
        Per draw, its scenario (for the shares by scenario).

    Returns
    -------
    list of dict
        ``key``, ``table``, ``claim``, ``paper``, ``allocator``, ``n`` (draws judged),
        ``diverged`` (draws whose run of this allocator diverged), ``diverged_fixed``,
        ``holds`` (count), ``share`` and ``ci`` (Wilson), ``median``, ``q25``, ``q75`` of
        the measure, ``median_diff`` (absolute change), ``measure``, ``diff_unit``,
        ``paper_value``, ``plot``, per draw ``values``, ``diffs`` and ``holds_per_draw``
        (None where not judged), ``by_scenario`` (scenario -> [holds, n]).
    """
    rows = []
    draws = len(scenarios)
    diverged = {name: [bool(r["diverged"]) for r in runs[name]] for name in allocators}
    for claim in claims:
        for name in allocators:
            if claim.kind in ("paired", "exact") and name == FIXED:
                continue
            if claim.kind == "exact" and (EXACT not in runs or name == EXACT):
                continue
            if claim.kind == "own" and not any(r.get("weights_vary") for r in runs[name]):
                continue
            values: list[float | None] = [None] * draws
            diffs: list[float | None] = [None] * draws
            holds: list[bool | None] = [None] * draws
            for i in range(draws):
                own = runs[name][i]
                if claim.kind == "completes":
                    holds[i] = not own["diverged"]
                    continue
                if own["diverged"]:
                    continue
                if claim.kind == "own":
                    if own.get("weights_low") is None:
                        continue
                    result = claim.function(own)
                else:
                    partners = [runs[FIXED][i]] + ([runs[EXACT][i]] if claim.kind == "exact"
                                                   else [])
                    if any(p["diverged"] for p in partners):
                        continue
                    result = claim.function(own["summary"],
                                            *(p["summary"] for p in partners))
                value, diff, ok = result
                values[i], diffs[i], holds[i] = float(value), float(diff), bool(ok)
            judged = [h for h in holds if h is not None]
            k, n = sum(judged), len(judged)
            median, q25, q75 = _quartiles(values)
            by_scenario: dict[str, list[int]] = {}
            for scenario, h in zip(scenarios, holds, strict=True):
                if h is not None:
                    cell = by_scenario.setdefault(scenario, [0, 0])
                    cell[0] += int(h)
                    cell[1] += 1
            rows.append({
                "key": claim.key, "table": claim.table, "claim": claim.text,
                "paper": claim.paper, "allocator": name, "n": n,
                "diverged": sum(diverged[name]),
                "diverged_fixed": (sum(diverged[FIXED]) if claim.kind in ("paired", "exact")
                                   else None),
                "holds": k, "share": k / n if n else float("nan"),
                "ci": list(wilson(k, n, confidence)), "median": median, "q25": q25,
                "q75": q75, "median_diff": _quartiles(diffs)[0], "measure": claim.measure,
                "diff_unit": claim.diff_unit, "paper_value": claim.paper_value,
                "plot": claim.plot, "values": values, "diffs": diffs,
                "holds_per_draw": holds, "by_scenario": by_scenario,
                "sensitivity": claim.sensitivity})
    return rows


def sensitivities(rows: Sequence[dict[str, Any]], columns: Mapping[str, np.ndarray],
                  ) -> dict[str, dict[str, Any]]:
    """Spearman's rank correlation of every drawn parameter with each row's measure.

    Returns
    -------
    dict
        ``"<key> | <allocator>"`` -> ``n`` (draws with a value), ``tests`` (the number
        of parameters, for a Bonferroni reading: ``p < 0.05 / tests``) and
        ``parameters``: a list of ``[name, rho, p]``, largest ``|rho|`` first.
    """
    from scipy.stats import spearmanr

    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        if not row["sensitivity"]:
            continue
        mask = np.array([v is not None and math.isfinite(v) for v in row["values"]])
        if mask.sum() < 5:
            continue
        y = np.array([v for v, m in zip(row["values"], mask, strict=True) if m], dtype=float)
        found = []
        for name, column in columns.items():
            x = column[mask]
            if np.ptp(x) == 0 or np.ptp(y) == 0:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = spearmanr(x, y)
            rho, p = float(result.statistic), float(result.pvalue)
            if math.isfinite(rho):
                found.append([name, rho, p])
        found.sort(key=lambda item: -abs(item[1]))
        out[f"{row['key']} | {row['allocator']}"] = {
            "claim": row["claim"], "allocator": row["allocator"], "n": int(mask.sum()),
            "tests": len(found), "parameters": found}
    return out
