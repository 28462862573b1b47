"""``swarmplan experiment heldout``'s report: the per-planner summary of ``results.json`` and
its Markdown table (definitions in :mod:`planner.experiments.heldout.run`'s docstring, **Summary**).

Pure functions of the job results: the report changes no job's numbers or cache key.
"""

from __future__ import annotations

from typing import Any

from planner.experiments.stats import iqm, probability_of_improvement, summarize

__all__ = ["summarize_cases", "summarize_seeds", "render_markdown", "SEED_STATS"]

#: the summary statistics judged over training seeds (p_improvement: its estimate)
SEED_STATS = (
    "iqm_satisfaction",
    "worst_satisfaction",
    "iqm_energy_ratio_to_optimum",
    "iqm_j_gap_to_optimum",
    "p_improvement_over_greedy",
    "iqm_energy_ratio_both_served",
    "max_units_below_optimum",
)


def summarize_cases(
    res: dict[tuple[int, str], dict[str, Any]],
    *,
    n_cases: int,
    algos: list[str],
) -> dict[str, dict[str, Any]]:
    """The per-planner summary of results.json (see the module docstring)."""
    out: dict[str, dict[str, Any]] = {}
    for a in algos:
        sat, ratio, gap, j_a, j_g = [], [], [], [], []
        ratio_served: list[float] = []
        below: list[float] = []
        to_bound: list[float] = []
        failures = 0
        for i in range(n_cases):
            r, ex, gr = res[(i, a)], res[(i, "exact")], res[(i, "greedy")]
            if r["error"] is not None:
                failures += 1
                continue
            sat.append(r["demand_satisfaction"])
            if ex["error"] is None:
                if ex["energy_j"] > 0:
                    ratio.append(r["energy_j"] / ex["energy_j"])
                    if min(r["demand_satisfaction"], ex["demand_satisfaction"]) >= 1.0 - 1e-9:
                        ratio_served.append(r["energy_j"] / ex["energy_j"])
                if abs(ex["objective_j"]) > 0:
                    gap.append((ex["objective_j"] - r["objective_j"]) / abs(ex["objective_j"]))
                bound = _bound(ex)
                if bound is not None and abs(bound) > 0:
                    to_bound.append((bound - r["objective_j"]) / abs(bound))
                u_a, u_ex = r.get("demand_unmet_units"), ex.get("demand_unmet_units")
                if u_a is not None and u_ex is not None:
                    below.append(float(u_a - u_ex))
            if gr["error"] is None:
                j_a.append(r["objective_j"])
                j_g.append(gr["objective_j"])
        lo, mid, hi = probability_of_improvement(j_a, j_g)
        out[a] = {
            "iqm_satisfaction": iqm(sat),
            "worst_satisfaction": float(min(sat)) if sat else float("nan"),
            "iqm_energy_ratio_to_optimum": iqm(ratio),
            "iqm_j_gap_to_optimum": iqm(gap),
            "p_improvement_over_greedy": [lo, mid, hi],
            "failures": failures,
            "iqm_energy_ratio_both_served": iqm(ratio_served),
            "max_units_below_optimum": max(below) if below else float("nan"),
            "cases_with_bound": len(to_bound),
            "proven_within_1pct": sum(g <= 0.01 for g in to_bound),
            "iqm_j_gap_to_bound": iqm(to_bound),
        }
    return out


def _bound(ex: dict[str, Any]) -> float | None:
    """exact's upper bound of J on a case: in a job result under ``proof``, in a results.json
    row at the top level; ``None`` where CP-SAT gave none in its time."""
    b = ex["proof"].get("bound_j") if "proof" in ex else ex.get("bound_j")
    return None if b is None else float(b)


def summarize_seeds(summary: dict[str, dict[str, Any]], variants: list[Any]) -> dict[str, Any]:
    """Per algo with policy variants (one per training seed): ``{"seeds": [names], stat:
    {"per_seed": [...], "iqm": v, "ci95": [lo, hi]}}`` for each of :data:`SEED_STATS`, the
    CI a percentile bootstrap over the seeds (:func:`planner.experiments.stats.summarize`)."""
    out: dict[str, Any] = {}
    for algo in dict.fromkeys(v.algo for v in variants):
        names = [v.name for v in variants if v.algo == algo]
        entry: dict[str, Any] = {"seeds": names}
        for stat in SEED_STATS:
            vals = [summary[n][stat] for n in names]
            vals = [v[1] if isinstance(v, list) else v for v in vals]
            entry[stat] = summarize([float("nan") if v is None else v for v in vals])
        out[algo] = entry
    return out


def render_markdown(doc: dict[str, Any], info: dict[str, Any]) -> str:
    """The summary of results.json as a Markdown table, with how the run was made."""

    def num(v: Any, fmt: str) -> str:
        return "n/a" if v is None else fmt.format(v)

    n = info.get("n_cases", 0)
    lines = [
        f"{n} cases, planners {', '.join(info.get('algos', []))}, time limit "
        f"{info.get('time_limit_s')} s, engine {info.get('engine')}, wall time "
        f"{info.get('wall_s', float('nan')):.0f} s",
    ]
    if info.get("command"):
        lines += ["", f"command: `{info['command']}`"]
    lines += [
        "",
        f"exact proved its plan optimal on {info.get('exact_proven', 0)} of {n} cases "
        f"(failed on {info.get('exact_failed', 0)}); the gaps below are to exact's plan.",
        "",
        "| algo | cases run | failures | IQM satisfaction | worst satisfaction | IQM E / E_exact "
        "| IQM J gap to exact | P(J > J_greedy) [95 % CI] | IQM E / E_exact, both serve all "
        "| most demand units below exact | within 1 % of the optimum, proven (cases with a bound) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a, s in doc["summary"].items():
        lo, mid, hi = s["p_improvement_over_greedy"]
        p = "n/a" if mid is None else f"{mid:.2f} [{lo:.2f}, {hi:.2f}]"
        lines.append(
            f"| {a} | {n - s['failures']} | {s['failures']} "
            f"| {num(s['iqm_satisfaction'], '{:.3f}')} "
            f"| {num(s['worst_satisfaction'], '{:.3f}')} "
            f"| {num(s['iqm_energy_ratio_to_optimum'], '{:.3f}')} "
            f"| {num(s['iqm_j_gap_to_optimum'], '{:+.4f}')} | {p} "
            f"| {num(s.get('iqm_energy_ratio_both_served'), '{:.3f}')} "
            f"| {num(s.get('max_units_below_optimum'), '{:g}')} "
            f"| {s.get('proven_within_1pct', 'n/a')} of {s.get('cases_with_bound', 'n/a')} |"
        )
    lines += [
        "",
        "IQM over the cases each planner ran; gap = (J_exact - J) / |J_exact|; P(J > J_greedy) "
        "counts ties as 1/2, 95 % bootstrap CI over cases. 'Proven': exact's upper bound B of "
        "J shows (B - J) / |B| <= 1 %, so J is within 1 % of the true optimum.",
    ]
    for algo, entry in doc.get("training_seeds", {}).items():
        lines += [
            "",
            f"{algo} over {len(entry['seeds'])} training seeds ({', '.join(entry['seeds'])}): "
            "IQM over the seeds [95 % bootstrap CI over the seeds]; per seed",
            "",
            "| statistic | IQM [95 % CI] | per seed |",
            "|---|---|---|",
        ]
        for stat in SEED_STATS:
            e = entry[stat]
            lo, hi = e["ci95"]
            per = ", ".join("n/a" if v is None else f"{v:.4f}" for v in e["per_seed"])
            lines.append(
                f"| {stat} | {num(e['iqm'], '{:.4f}')} [{num(lo, '{:.4f}')}, "
                f"{num(hi, '{:.4f}')}] | {per} |"
            )
    errors = [c for c in doc["cases"] if c["error"]]
    if errors:
        lines += ["", "Failures (first 10):", ""]
        lines += [
            f"- {c['algo']} on {c['scenario']} (U={c['n_uav']}): {c['error']}" for c in errors[:10]
        ]
    return "\n".join(lines) + "\n"
