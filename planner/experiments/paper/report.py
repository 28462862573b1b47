"""The experiment's report: the jobs' per-seed results summarised (IQM and 95 % CI,
:mod:`planner.experiments.stats`) into ``results.json``, the six figures and the Markdown tables.

Pure functions of the job results (plus :func:`hover_return`, one cheap model rollout), so a
report can be rebuilt from a finished run's ``out/jobs`` cache without running a job.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from planner.experiments.paper.jobs import ALGOS, CHANGES, LEARNERS, SCALES, SIZES, smooth
from planner.experiments.stats import iqm, summarize

__all__ = ["readaptation_episodes", "hover_return", "assemble", "figures", "render_markdown"]

#: job results by ``(algo, seed)`` (fixed planners under seed 0)
Results = dict[tuple[str, int], dict[str, Any]]


def readaptation_episodes(gain: list[float], change_at: int, phase: int) -> float:
    """Frames after ``change_at`` until the 5-frame mean of the gain (return minus the return
    of hovering all frame with that swarm) is >= 90 % of its mean over the 10 frames before
    the change; ``phase`` (the whole phase) when never; 1 when the gain before was <= 0."""
    x = np.asarray(gain, float)
    pre = float(x[max(0, change_at - 10) : change_at].mean())
    if pre <= 0:
        return 1.0
    post = x[change_at : change_at + phase]
    for k in range(len(post)):
        if post[max(0, k - 4) : k + 1].mean() >= 0.9 * pre:
            return float(k + 1)
    return float(phase)


def hover_return(n_uav: int) -> float:
    """J of a frame in which every UAV hovers (the do-nothing baseline of re-adaptation)."""
    from sim.config import Scenario
    from sim.core import SwarmBatch
    from sim.model import SystemModel

    core = SwarmBatch(SystemModel.from_scenario(Scenario()), 1, n_slots=n_uav)
    core.reset(n_active=n_uav)
    ret = 0.0
    while not core.done[0]:
        r, res = core.step(np.zeros((1, n_uav), dtype=np.int64))
        ret += float(r.sum())
    return ret


def assemble(results: Results, *, seeds: int, scale: str) -> dict[str, Any]:
    S = SCALES[scale]
    exact = results[("exact", 0)]
    algos: dict[str, Any] = {}
    for a in ALGOS:
        runs = (
            [results[(a, s)] for s in range(seeds)] if a in LEARNERS else [results[(a, 0)]] * seeds
        )
        by: dict[str, Any] = {}
        for n in SIZES:
            k = str(n)
            ev = [r["eval"][k] for r in runs]
            e_exact = exact["eval"][k]["energy_j"]
            by[k] = {
                "satisfaction": summarize([e["demand_satisfaction"] for e in ev]),
                "coverage": summarize([e["coverage"] for e in ev]),
                "energy_strategic_j": summarize([e["energy_strategic_j"] for e in ev]),
                "energy_non_strategic_j": summarize([e["energy_non_strategic_j"] for e in ev]),
                "energy_j": summarize([e["energy_j"] for e in ev]),
                "return": summarize([e["return"] for e in ev]),
                "optimality_gap": summarize([(e["energy_j"] - e_exact) / e_exact for e in ev]),
            }
        entry: dict[str, Any] = {"by_uavs": by}
        if a in LEARNERS:
            P = S["phase_episodes"]
            entry["episodes_to_converge"] = summarize([r["episodes_to_converge"] for r in runs])
            entry["updates_to_converge"] = summarize([r["updates_to_converge"] for r in runs])
            readapt = {}
            base = np.repeat([hover_return(n) for n in CHANGES], P)
            for i in (1, 2):
                vals = [
                    readaptation_episodes(list(np.asarray(r["adapt_curve"]) - base), i * P, P)
                    for r in runs
                ]
                readapt[f"{CHANGES[i - 1]}->{CHANGES[i]}"] = summarize(vals)
            entry["readaptation_episodes"] = readapt
            entry["train_samples"] = summarize([float(r["train_samples"]) for r in runs])
            entry["train_samples_per_s"] = summarize(
                [r["train_samples"] / max(r["train_wall_s"], 1e-9) for r in runs]
            )
        algos[a] = entry
    meta_runs = [results[("meta", s)] for s in range(seeds)]
    steps = [str(k) for k in S["meta_eval_steps"]]
    meta_steps = {
        str(n): {k: summarize([r["meta_steps"][str(n)][k] for r in meta_runs]) for k in steps}
        for n in SIZES
    }
    return {
        "scale": scale,
        "seeds": seeds,
        "sizes": list(SIZES),
        "changes": list(CHANGES),
        "config": {
            k: (
                dataclasses.asdict(v)
                if dataclasses.is_dataclass(v) and not isinstance(v, type)
                else v
            )
            for k, v in S.items()
        },
        "algorithms": algos,
        "exact": exact["proof"],
        "meta_adaptation": {"steps": [int(k) for k in steps], "return": meta_steps},
    }


def figures(results: Results, doc: dict[str, Any], *, seeds: int, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.config import Scenario

    sc = Scenario()
    files: list[str] = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)

    # 1. visits per cell, meta, U = 4, seed 0
    v = np.array(results[("meta", 0)]["visits_u4"]).reshape(sc.grid.rows, sc.grid.cols)
    fig, ax = plt.subplots(figsize=(4.5, 4))
    im = ax.imshow(v, cmap="viridis")
    for r in range(sc.grid.rows):
        for c in range(sc.grid.cols):
            strat = any(tuple(s.cell) == (r, c) for s in sc.strategic)
            ax.text(
                c,
                r,
                f"{v[r, c]}{'*' if strat else ''}",
                ha="center",
                va="center",
                color="w" if v[r, c] < v.max() / 2 else "k",
            )
    ax.set_title("Fig. 1: visits per cell, one frame\n(meta, U=4; * strategic)", fontsize=10)
    fig.colorbar(im, ax=ax)
    save(fig, "fig1_visits_heatmap.png")

    # 2. adaptivity
    fig, ax = plt.subplots(figsize=(7, 4))
    P = doc["config"]["phase_episodes"]
    for a in LEARNERS:
        curves = np.array([results[(a, s)]["adapt_curve"] for s in range(seeds)])
        mid = np.array([iqm(curves[:, i]) for i in range(curves.shape[1])])
        ax.plot(smooth(mid, 5), label=a)
    for i in (1, 2):
        ax.axvline(i * P, color="grey", ls="--")
    ax.set_xlabel("episode (swarm 4 -> 5 -> 3 UAVs)")
    ax.set_ylabel("frame return (IQM over seeds, 5-episode mean)")
    ax.set_title("Fig. 2: adaptivity to joins and leaves")
    ax.legend()
    save(fig, "fig2_adaptivity.png")

    def per_size(metric: str, fname: str, title: str, ylabel: str) -> None:
        fig, ax = plt.subplots(figsize=(6, 4))
        for a in ALGOS:
            by = doc["algorithms"][a]["by_uavs"]
            y = [by[str(n)][metric]["iqm"] for n in SIZES]
            lo = [by[str(n)][metric]["ci95"][0] for n in SIZES]
            hi = [by[str(n)][metric]["ci95"][1] for n in SIZES]
            ax.errorbar(
                SIZES,
                y,
                yerr=[np.subtract(y, lo), np.subtract(hi, y)],
                marker="o",
                capsize=3,
                label=a,
            )
        ax.set_xlabel("number of UAVs")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_xticks(SIZES)
        ax.legend(fontsize=7)
        save(fig, fname)

    per_size(
        "energy_strategic_j",
        "fig3_energy_strategic.png",
        "Fig. 3: energy on strategic cells",
        "energy (J)",
    )
    per_size(
        "energy_non_strategic_j",
        "fig4_energy_non_strategic.png",
        "Fig. 4: energy on non-strategic cells",
        "energy (J)",
    )
    per_size(
        "satisfaction",
        "fig5_demand_satisfaction.png",
        "Fig. 5: demand satisfaction",
        "share of demand served",
    )

    fig, ax = plt.subplots(figsize=(6, 4))
    ys = [doc["algorithms"][a]["episodes_to_converge"]["iqm"] for a in LEARNERS]
    lo = [doc["algorithms"][a]["episodes_to_converge"]["ci95"][0] for a in LEARNERS]
    hi = [doc["algorithms"][a]["episodes_to_converge"]["ci95"][1] for a in LEARNERS]
    ax.bar(LEARNERS, ys, yerr=[np.subtract(ys, lo), np.subtract(hi, ys)], capsize=4)
    ax.set_yscale("log")
    ax.set_ylabel("episodes (frames) to 95 % of final return")
    ax.set_title("Fig. 6: convergence speed")
    save(fig, "fig6_convergence.png")
    return files


def render_markdown(doc: dict[str, Any]) -> str:
    """The results tables of ``results.json`` as Markdown (IQM [95 % CI] over seeds)."""

    def f(s: dict[str, Any], fmt: str = "{:.3g}", scale: float = 1.0) -> str:
        lo, hi = s["ci95"]
        return (
            f"{fmt.format(s['iqm'] * scale)} [{fmt.format(lo * scale)}, {fmt.format(hi * scale)}]"
        )

    lines = [
        f"scale `{doc['scale']}`, {doc['seeds']} seeds, wall time {doc.get('wall_s', float('nan')):.0f} s",
        "",
    ]
    for metric, title, fmt, scale in (
        ("satisfaction", "Demand satisfaction (fig. 5)", "{:.3f}", 1.0),
        ("energy_strategic_j", "Energy on strategic cells, kJ (fig. 3)", "{:.1f}", 1e-3),
        ("energy_non_strategic_j", "Energy on non-strategic cells, kJ (fig. 4)", "{:.1f}", 1e-3),
        ("energy_j", "Total energy, kJ", "{:.1f}", 1e-3),
        ("optimality_gap", "Energy optimality gap (E - E_exact) / E_exact", "{:+.3f}", 1.0),
        ("coverage", "Coverage (share of cells visited)", "{:.2f}", 1.0),
        ("return", "Return J (docs/objective.md)", "{:.1f}", 1.0),
    ):
        lines += [
            f"### {title}",
            "",
            "| algo | " + " | ".join(f"U={n}" for n in doc["sizes"]) + " |",
        ]
        lines += ["|---" * (len(doc["sizes"]) + 1) + "|"]
        for a, e in doc["algorithms"].items():
            lines.append(
                f"| {a} | "
                + " | ".join(f(e["by_uavs"][str(n)][metric], fmt, scale) for n in doc["sizes"])
                + " |"
            )
        lines.append("")
    lines += ["### Convergence (fig. 6) and re-adaptation (fig. 2)", ""]
    lines += [
        "| algo | episodes (frames) to converge | updates to converge | re-adapt 4->5 | re-adapt 5->3 | train samples (UAV decisions) | train samples/s |"
    ]
    lines += ["|---|---|---|---|---|---|---|"]
    for a, e in doc["algorithms"].items():
        if "episodes_to_converge" not in e:
            continue
        r = e["readaptation_episodes"]
        upd = (
            "n/a"
            if not np.isfinite(e["updates_to_converge"]["iqm"])
            else f(e["updates_to_converge"], "{:.0f}")
        )
        lines.append(
            f"| {a} | {f(e['episodes_to_converge'], '{:.0f}')} | {upd} | {f(r['4->5'], '{:.0f}')} | "
            f"{f(r['5->3'], '{:.0f}')} | {f(e['train_samples'], '{:.0f}')} | "
            f"{f(e['train_samples_per_s'], '{:.0f}')} |"
        )
    lines += ["", "### Meta-RL return J after k adaptation steps", ""]
    steps = doc["meta_adaptation"]["steps"]
    lines += [
        "| U | " + " | ".join(f"k={k}" for k in steps) + " |",
        "|---" * (len(steps) + 1) + "|",
    ]
    for n, row in doc["meta_adaptation"]["return"].items():
        lines.append(f"| {n} | " + " | ".join(f(row[str(k)], "{:.1f}") for k in steps) + " |")
    lines += ["", "### Exact planner", ""]
    for n, p in doc["exact"].items():
        lines.append(f"- U={n}: method `{p['method']}`, optimality proven: {p['optimal_proven']}")
    return "\n".join(lines) + "\n"
