"""The N_e figure (issue 13): success against the number of expert episodes, per task and method.

Reads the raw JSON of finished policy benchmarks (``benchmarks/results/policy_benchmark_<name>.json``, one
per N_e or one with an N_e sweep) and draws, per task, mean ± standard error over training seeds against
N_e with one dot per seed; writes the PNG and a markdown table beside it. Nothing is run.

Example::

    python benchmarks/ne_figure.py benchmarks/results/policy_benchmark_v2.json \\
        benchmarks/results/policy_benchmark_v2_ne10.json --methods bc_exp sbr_world_model --out \\
        benchmarks/results/ne_figure_v2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import markdown_row, markdown_rule  # noqa: E402
from benchmarks.policy_benchmark import LABELS, fmt_mean_se, mean_se  # noqa: E402


def load_runs(paths: list[Path]) -> list[dict]:
    """Every grid and sweep run of the given benchmark JSONs, each once (by task, method, seed, N_e)."""
    runs: dict[tuple, dict] = {}
    for path in paths:
        raw = json.loads(path.read_text())
        for r in raw["results"] + raw.get("sweep", []):
            runs.setdefault((r["task"], r["method"], r["seed"], r["n_expert"]), r)
    return list(runs.values())


def success_by(runs: list[dict], task: str, method: str, n_expert: int) -> list[float]:
    return [r["success"] for r in runs if (r["task"], r["method"], r["n_expert"]) == (task, method, n_expert)]


def swept_tasks(runs: list[dict], methods: list[str]) -> list[str]:
    """Tasks that have runs at two or more N_e for one of ``methods``, in first-seen order."""
    tasks = []
    for t in dict.fromkeys(r["task"] for r in runs):
        ns = {r["n_expert"] for r in runs if r["task"] == t and r["method"] in methods}
        if len(ns) > 1:
            tasks.append(t)
    return tasks


def table(runs: list[dict], tasks: list[str], methods: list[str]) -> list[str]:
    """Markdown: a row per task and method, a column per N_e (mean ± SE over seeds, and the seed count)."""
    ns = sorted({r["n_expert"] for r in runs if r["task"] in tasks})
    lines = [markdown_row(["task", "method", *(f"N_e={n}" for n in ns)]), markdown_rule(len(ns) + 2)]
    for t in tasks:
        for m in methods:
            cells = []
            for n in ns:
                vals = success_by(runs, t, m, n)
                cells.append(f"{fmt_mean_se(vals)} ({len(vals)})" if vals else "–")
            lines.append(markdown_row([t, LABELS.get(m, m), *cells]))
    return lines


def plot(runs: list[dict], tasks: list[str], methods: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.2), squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        for j, m in enumerate(methods):
            ns = sorted({r["n_expert"] for r in runs if r["task"] == t and r["method"] == m})
            stats = [mean_se(success_by(runs, t, m, n)) for n in ns]
            shift = (j - (len(methods) - 1) / 2) * 0.15
            ax.errorbar(
                [n + shift for n in ns],
                [s[0] for s in stats],
                yerr=[s[1] or 0.0 for s in stats],
                marker="o",
                capsize=3,
                label=LABELS.get(m, m),
            )
            for n in ns:
                pts = success_by(runs, t, m, n)
                ax.scatter([n + shift] * len(pts), pts, color="k", s=6, zorder=3)
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("expert episodes N_e")
        ax.set_ylim(0, 100)
    axes[0][0].set_ylabel("success rate (%)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", nargs="+", type=Path, help="policy_benchmark_<name>.json files.")
    p.add_argument("--methods", nargs="+", default=["bc_exp", "sbr_world_model"])
    p.add_argument("--out", type=Path, required=True, help="Output path without suffix (.png and .md).")
    args = p.parse_args(argv)
    runs = load_runs(args.results)
    tasks = swept_tasks(runs, args.methods)
    if not tasks:
        raise SystemExit("No task has runs at two N_e for the given methods; nothing to draw.")
    lines = [
        "# Success against N_e",
        "",
        f"From {', '.join(p.name for p in args.results)}: mean ± SE over training seeds (seed count).",
        "",
        *table(runs, tasks, args.methods),
        "",
        f"![N_e]({args.out.name}.png)",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot(runs, tasks, args.methods, args.out.with_suffix(".png"))
    args.out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
