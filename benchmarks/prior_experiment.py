"""Prior-data experiment (issue 17, part 3): does retrieving from other tasks' data help SBR?

One target task (``pick-place-v3``: 5 expert + 100 imperfect episodes, built exactly as
``benchmarks/policy_benchmark.py`` builds it) and a *prior*: mixed-quality datasets of other MetaWorld v3
tasks with the same observation features (50 episodes each by default). Three methods, every training seed:

- ``bc_exp``: BC on the 5 expert episodes;
- ``sbr_world_model`` (alias ``sbr``): SBR with its defaults, retrieving from the target's imperfect data
  only;
- ``sbr_prior``: SBR with its defaults, retrieving from the target's imperfect data *and* the prior datasets
  (``lerobot-sbr retrieve --prior-repo-id R1 ... --prior-root P1 ...``).

The data, retrieval, training and evaluation steps are policy_benchmark's (``make_data``, ``retrieve``,
``run_one``, ``train``, ``evaluate``), so every run is a real command-line pipeline in subprocesses.

The report (``--results-dir``, default ``benchmarks/results``; ``<name>.md`` and ``.json``) holds the success
table (mean ± SE over seeds and the two-SE comparisons of ``compare``) and, for each retrieval run, where the
retrieved frames came from: the target's imperfect data or each prior task, and which fraction of them is
*useful* by that source dataset's generator labels (policy_benchmark's rule: ``noisy_*`` episodes,
``recovery`` and ``detour`` episodes from their hand-over on; here also ``expert`` episodes, which a prior
dataset offers as retrievable data).

Examples::

    # the whole experiment (3 seeds x 3 methods, 2 runs side by side)
    python -m benchmarks.prior_experiment --config configs/benchmark/prior.json
    # only write (and check) the target and prior datasets
    python -m benchmarks.prior_experiment --generate-only
    # a subset
    python -m benchmarks.prior_experiment --methods bc_exp sbr --seeds 0
    # rebuild the report from the finished runs
    python -m benchmarks.prior_experiment --report-only

Runs are cached as in policy_benchmark: a run whose ``result.json`` exists is not repeated (``--rerun``
repeats).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import sys
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import markdown_row, markdown_rule, run_parallel, set_env_defaults  # noqa: E402

set_env_defaults()  # before numpy / torch: offline, one thread, headless MuJoCo

import numpy as np  # noqa: E402

from benchmarks.policy_benchmark import (  # noqa: E402
    LABELS,
    RETRIEVAL_METHODS,
    SOURCE_METHODS,
    BenchConfig,
    compare,
    evaluate,
    fmt_mean_se,
    make_data,
    mean_se,
    per_seed_means,
    prepared_run,
    repo_id,
    retrieve,
    run_dir_of,
    run_one,
    timing_table,
    train,
    useful_frame_mask,
    versions,
)
from lerobot_sbr.constants import ARRAYS_NAME, REPORT_NAME  # noqa: E402
from lerobot_sbr.datasets.retrieval_output import (  # noqa: E402
    RetrievalArrays,
    RetrievalReport,
    source_entries,
)
from lerobot_sbr.errors import SBRError  # noqa: E402
from lerobot_sbr.sim.metaworld_data import LABELS_FILE, read_labels  # noqa: E402

logger = logging.getLogger("prior_experiment")

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO / "configs" / "benchmark" / "prior.json"
PRIOR_METHOD = "sbr_prior"
SBR_METHOD = "sbr_world_model"
METHOD_ALIASES = {"sbr": SBR_METHOD}
DEFAULT_METHODS = ("bc_exp", SBR_METHOD, PRIOR_METHOD)


# (a, b) pairs of the comparison table: a against b.
def comparisons(prior_method: str = PRIOR_METHOD) -> tuple[tuple[str, str], ...]:
    """The pairs the report compares: SBR with the prior vs SBR and BC-exp, SBR vs BC-exp."""
    return ((prior_method, SBR_METHOD), (prior_method, "bc_exp"), (SBR_METHOD, "bc_exp"))


COMPARISONS = comparisons()
GENERATION_FILE = "generation.json"  # seconds of each dataset's generation, in <work>/data


# ------------------------------------------------------------------------------------------ configuration
@dataclass
class PriorSpec:
    """The prior datasets: the ``"prior"`` object of the JSON config.

    Attributes:
        tasks: MetaWorld v3 tasks other than the target, with the target's observation features.
        n_expert: Expert episodes per prior dataset.
        n_imperfect: Imperfect episodes per prior dataset (the default noisy mix of the generator).
        data_seed: ``make-dataset --seed`` of the prior datasets; another than the target's, whose initial
            states a task of the same layout (reach-v3) would otherwise repeat exactly.
        sweep_deltas: δ values (or ``auto``) of the retrieval-only sweep with the prior (training seed 0,
            no policy trained): how much each source gives at each δ.
        method: The name of the SBR-with-this-prior method (its run folders), so configs with other priors
            share the target's data and runs in one work folder.
    """

    tasks: list[str] = field(
        default_factory=lambda: [
            "push-v3",
            "assembly-v3",
            "reach-v3",
            "window-open-v3",
            "drawer-close-v3",
        ]
    )
    n_expert: int = 10
    n_imperfect: int = 40
    data_seed: int = 1  # not the target's: the same seed would repeat its initial states (see prior.json)
    sweep_deltas: list = field(default_factory=lambda: [0.8, 0.9, 0.95, 0.98, "auto"])
    method: str = PRIOR_METHOD


@dataclass(frozen=True)
class Dataset:
    """One generated dataset of the experiment.

    Attributes:
        task: Its MetaWorld task.
        root: Its local folder.
        repo_id: Its repo id.
        role: ``"target"`` or ``"prior"``.
    """

    task: str
    root: Path
    repo_id: str
    role: str


def canonical_methods(methods: list[str]) -> list[str]:
    """Method names with the aliases (``sbr``) resolved, order kept, duplicates dropped."""
    out: list[str] = []
    for m in methods:
        name = METHOD_ALIASES.get(m, m)
        if name not in out:
            out.append(name)
    return out


def register_method(name: str, flags: list[str], label: str | None = None) -> None:
    """Makes ``name`` a retrieval method of policy_benchmark (its ``retrieve`` flags and report label)."""
    RETRIEVAL_METHODS[name] = list(flags)
    LABELS[name] = label or f"{name} ({' '.join(flags)})"


def load_config(path: str | Path) -> tuple[BenchConfig, PriorSpec]:
    """The experiment's config: BenchConfig keys plus a ``"prior"`` object of :class:`PriorSpec` keys.

    Args:
        path: JSON file (``configs/benchmark/prior.json``).

    Returns:
        The benchmark config of the target and the prior spec.

    Raises:
        SystemExit: On unknown keys, not exactly one target task, or a prior task that is the target.
    """
    values = json.loads(Path(path).read_text())
    values.pop("comment", None)
    prior_values = values.pop("prior", {})
    _check_keys(path, values, set(BenchConfig.__dataclass_fields__))
    _check_keys(f"{path} (prior)", prior_values, set(PriorSpec.__dataclass_fields__))
    cfg, prior = BenchConfig(**values), PriorSpec(**prior_values)
    cfg.methods = canonical_methods(cfg.methods if "methods" in values else list(DEFAULT_METHODS))
    for name, flags in cfg.method_variants.items():
        register_method(name, flags)
    if len(cfg.tasks) != 1:
        raise SystemExit(f"{path}: 'tasks' must name the one target task, not {cfg.tasks}.")
    if len(set(prior.tasks)) != len(prior.tasks):
        raise SystemExit(f"{path}: prior tasks {prior.tasks} must be distinct.")
    if prior.data_seed == cfg.data_seed:
        logger.warning(
            "prior data_seed %d is the target's: prior tasks of the target's layout repeat its initial "
            "states exactly",
            prior.data_seed,
        )
    return cfg, prior


def _check_keys(where: str | Path, values: Mapping, known: set[str]) -> None:
    unknown = set(values) - known
    if unknown:
        raise SystemExit(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(known)}")


def check_methods(methods: list[str]) -> None:
    """Raises SystemExit for a method that is neither a source method nor a registered retrieval method."""
    known = (*SOURCE_METHODS, *RETRIEVAL_METHODS)
    bad = [m for m in methods if m not in known]
    if bad:
        raise SystemExit(f"Unknown methods {bad}; choose from {[*known, *METHOD_ALIASES]}.")


# --------------------------------------------------------------------------------------------------- data
def prior_bench_config(cfg: BenchConfig, prior: PriorSpec) -> BenchConfig:
    """The target's config with the prior's episode counts and data seed (what ``make_data`` reads)."""
    return replace(cfg, n_expert=prior.n_expert, n_imperfect=prior.n_imperfect, data_seed=prior.data_seed)


def datasets_of(cfg: BenchConfig, prior: PriorSpec, work: Path) -> list[Dataset]:
    """The target dataset, then the prior datasets in ``prior.tasks`` order (paths only; nothing written)."""
    target = cfg.tasks[0]
    root = make_data(cfg, target, work, generate=False)[0]
    out = [Dataset(target, root, repo_id(target, cfg.n_expert), "target")]
    pcfg = prior_bench_config(cfg, prior)
    for task in prior.tasks:
        root = make_data(pcfg, task, work, generate=False)[0]
        out.append(Dataset(task, root, repo_id(task, prior.n_expert), "prior"))
    return out


def generate(cfg: BenchConfig, prior: PriorSpec, work: Path, jobs: int) -> dict[str, float]:
    """Writes the datasets that are missing, ``jobs`` at a time; returns the generation seconds per task.

    Seconds of earlier invocations are kept in ``<work>/data/generation.json`` (0 means: found on disk).
    """
    pcfg = prior_bench_config(cfg, prior)
    plan = [(cfg, cfg.tasks[0]), *((pcfg, t) for t in prior.tasks)]
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        spent = list(pool.map(lambda a: make_data(a[0], a[1], work)[1], plan))
    seconds = {task: s for (_, task), s in zip(plan, spent, strict=True)}
    path = work / "data" / GENERATION_FILE
    known = json.loads(path.read_text()) if path.exists() else {}
    known.update({t: s for t, s in seconds.items() if s > 0 or t not in known})
    path.write_text(json.dumps(known, indent=2))
    return known


def prior_flags(priors: list[Dataset], target: str = "") -> list[str]:
    """``--prior-repo-id R1 .. --prior-root P1 ..``: the prior datasets' repo ids and roots, same order; with
    ``--prior-tasks all`` when a prior holds another task than ``target`` (the default ``--prior-tasks
    same`` would leave its episodes out; the runs before that flag existed used every episode too)."""
    flags = ["--prior-repo-id", *(d.repo_id for d in priors), "--prior-root", *(str(d.root) for d in priors)]
    other_tasks = any(d.task != target for d in priors)
    return flags + ["--prior-tasks", "all"] * other_tasks


def register_prior_method(priors: list[Dataset], method: str = PRIOR_METHOD, target: str = "") -> None:
    """Registers ``method``: SBR with the world-model encoder (the default), retrieving from the priors of
    target task ``target``."""
    flags = ["--encoder", "world_model", *prior_flags(priors, target)]
    same = all(d.task == target for d in priors)
    what = f"{len(priors)} dataset(s) of the same task" if same else f"{len(priors)} tasks"
    register_method(method, flags, f"SBR + prior ({what})")


def sweep_run_dir(work: Path, target: Dataset, n_expert: int, delta, method: str = PRIOR_METHOD) -> Path:
    """The folder of the sweep's retrieval at ``delta``."""
    prefix = "prior_sweep" if method == PRIOR_METHOD else f"{method}_sweep"
    return work / "runs" / f"{target.task}_e{n_expert}" / f"{prefix}_d{delta}" / "seed0"


def retrieval_sweep(
    cfg: BenchConfig, prior: PriorSpec, target: Dataset, priors: list[Dataset], work: Path, run: bool
) -> list[dict]:
    """Retrieval with the prior at each of ``prior.sweep_deltas`` (seed 0, no training): per δ, the by-source
    accounting (runs are cached; with ``run`` False only the finished ones are read)."""
    rows = []
    for delta in prior.sweep_deltas:
        run_dir = sweep_run_dir(work, target, cfg.n_expert, delta, prior.method)
        if run and not (run_dir / "dataset" / REPORT_NAME).exists():
            name = f"{prior.method}_d{delta}"
            flags = prior_flags(priors, target.task)
            register_method(name, ["--encoder", "world_model", *flags, "--delta", str(delta)])
            run_dir.mkdir(parents=True, exist_ok=True)
            try:
                retrieve(cfg, name, target.root, target.repo_id, cfg.n_expert, 0, run_dir)
            except RuntimeError as e:
                logger.warning("sweep δ=%s: retrieval failed: %s", delta, str(e).splitlines()[0])
        by_source = by_source_of_run(run_dir)
        if by_source is not None:
            report = RetrievalReport.load(run_dir / "dataset")
            rows.append({"delta": delta, "chosen": report.parameters["delta"], "by_source": by_source})
    return rows


def sweep_table(rows: list[dict]) -> list[str]:
    """One row per δ of the sweep and source with retrieved frames (and the target's row always)."""
    header = ["δ", "source", "task", "retrieved", "share", "precision", "retrieved per kind"]
    lines = [markdown_row(header), markdown_rule(len(header))]
    for row in rows:
        delta = f"auto (chose {row['chosen']})" if row["delta"] == "auto" else str(row["delta"])
        for s in row["by_source"]:
            if s["retrieved_frames"] == 0 and s["index"] != 0:
                continue
            cells = [delta, f"{s['index']} {s['name']}", str(s["task"]), str(s["retrieved_frames"])]
            cells += [_fmt_frac(s["share"]), _fmt_frac(s["precision"]), str(s.get("retrieved_per_kind", "–"))]
            lines.append(markdown_row(cells))
        silent = [s["name"] for s in row["by_source"] if s["retrieved_frames"] == 0 and s["index"] != 0]
        if silent:
            lines.append(markdown_row([delta, ", ".join(silent), "–", "0", "–", "–", "–"]))
    return lines


def feature_mismatches(target_root: Path, other_roots: list[Path]) -> list[str]:
    """What differs between the ``features`` of ``meta/info.json`` of the target and each other dataset.

    Returns:
        One line per dataset and differing feature (missing, extra, or another dtype / shape / names).
    """
    ref = json.loads((target_root / "meta" / "info.json").read_text())["features"]
    out = []
    for root in other_roots:
        feats = json.loads((root / "meta" / "info.json").read_text())["features"]
        for name in sorted(set(ref) | set(feats)):
            if ref.get(name) != feats.get(name):
                out.append(f"{root.name}: {name!r} is {feats.get(name)}, the target's {ref.get(name)}")
    return out


def data_rows(datasets: list[Dataset], seconds: Mapping[str, float]) -> list[dict]:
    """Per dataset: role, task, episodes, frames, expert success and generation seconds (what exists)."""
    rows = []
    for d in datasets:
        row: dict = {"task": d.task, "role": d.role, "repo_id": d.repo_id, "root": str(d.root)}
        if (d.root / LABELS_FILE).exists():
            labels = read_labels(d.root)
            info = json.loads((d.root / "meta" / "info.json").read_text())
            rate = labels["success_rate"].get("expert", {})
            row |= {
                "n_expert": labels["config"]["n_expert"],
                "n_imperfect": labels["config"]["n_imperfect"],
                "frames": info["total_frames"],
                "expert_success": f"{rate.get('successes', 0)}/{rate.get('episodes', 0)}",
                "success_rate": {k: v["rate"] for k, v in labels["success_rate"].items()},
            }
        row["generation_s"] = seconds.get(d.task)
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------ retrieval by source
def useful_mask(labels: dict, episode_index: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """policy_benchmark's ``useful_frame_mask``, plus every frame of an ``expert`` episode (a prior
    dataset's experts are retrievable data; the target's never are)."""
    experts = {e["episode_index"] for e in labels["episodes"] if e["kind"] == "expert"}
    return useful_frame_mask(labels, episode_index, frame_index) | np.isin(episode_index, list(experts))


def source_counts(
    retrieved: np.ndarray, ep: np.ndarray, fr: np.ndarray, labels: dict | None, n_total: int
) -> dict:
    """Counts of one source's imperfect frames.

    Args:
        retrieved: Per imperfect frame of the source, whether it was retrieved.
        ep: Their episode indices (in the source dataset).
        fr: Their frame indices.
        labels: The source's generator labels, or None (then precision and recall are NaN).
        n_total: Frames retrieved from all sources (for the share).

    Returns:
        ``imperfect_frames``, ``retrieved_frames``, ``share`` (of all retrieved), ``useful_frames``,
        ``useful_retrieved``, ``precision``, ``recall`` and ``retrieved_per_kind``.
    """
    n_ret, nan = int(retrieved.sum()), math.nan
    out: dict = {
        "imperfect_frames": len(retrieved),
        "retrieved_frames": n_ret,
        "share": n_ret / n_total if n_total else nan,
    }
    if labels is None:
        return out | {"useful_frames": None, "useful_retrieved": None, "precision": nan, "recall": nan}
    useful = useful_mask(labels, ep, fr)
    tp = int((retrieved & useful).sum())
    kinds = {e["episode_index"]: e["kind"] for e in labels["episodes"]}
    per_kind: dict[str, int] = {}
    for e in ep[retrieved].tolist():
        per_kind[kinds[e]] = per_kind.get(kinds[e], 0) + 1
    return out | {
        "useful_frames": int(useful.sum()),
        "useful_retrieved": tp,
        "precision": tp / n_ret if n_ret else nan,
        "recall": tp / int(useful.sum()) if useful.any() else nan,
        "retrieved_per_kind": dict(sorted(per_kind.items())),
    }


def source_accounting(
    arrays: Mapping[str, np.ndarray], sources: list[dict], labels: Mapping[int, dict | None]
) -> list[dict]:
    """Where the retrieved frames of one retrieval run came from.

    Args:
        arrays: ``sbr_frames.npz`` (a :class:`RetrievalArrays` or a mapping of the same arrays): per row
            ``source``, ``episode_index``, ``frame_index``; ``imperfect_rows``; ``step`` per imperfect row.
        sources: The report's ``sources``: ``index`` (the rows' ``source`` value), ``name``, ``role``,
            ``repo_id``, ``root``.
        labels: Generator labels per source index (None where the source has none).

    Returns:
        Per source, its identity (``index``, ``name``, ``role``, ``repo_id``, ``task``) and
        :func:`source_counts`.
    """
    rows = np.asarray(arrays["imperfect_rows"])
    src = np.asarray(arrays["source"])[rows]
    ep = np.asarray(arrays["episode_index"])[rows]
    fr = np.asarray(arrays["frame_index"])[rows]
    retrieved = np.asarray(arrays["step"]) >= 0
    n_total = int(retrieved.sum())
    out = []
    for s in sources:
        mine = src == int(s["index"])
        lab = labels.get(int(s["index"]))
        task = (lab or {}).get("config", {}).get("task", s.get("name"))
        ident = {k: s.get(k) for k in ("index", "name", "role", "repo_id")} | {"task": task}
        out.append(ident | source_counts(retrieved[mine], ep[mine], fr[mine], lab, n_total))
    return out


def labels_of(sources: list[dict]) -> dict[int, dict | None]:
    """Generator labels per source index (read from each source's root; None where there are none)."""
    out: dict[int, dict | None] = {}
    for s in sources:
        root = Path(s["root"]) if s.get("root") else None
        if root is not None and not root.is_absolute():
            root = REPO / root  # retrieve runs in the repository root
        try:
            out[int(s["index"])] = read_labels(root) if root is not None else None
        except SBRError:
            out[int(s["index"])] = None
    return out


def by_source_of_run(run_dir: Path) -> list[dict] | None:
    """:func:`source_accounting` of a retrieval run (its ``dataset`` folder); None without one."""
    ds = run_dir / "dataset"
    if not (ds / ARRAYS_NAME).exists() or not (ds / REPORT_NAME).exists():
        return None
    report = RetrievalReport.load(ds).to_dict()
    sources = source_entries(report)
    out = source_accounting(RetrievalArrays.load(ds), sources, labels_of(sources))
    for s in out:  # the report's own count per source, where it has one, must agree with the arrays
        theirs = (report.get("retrieved_by_source") or {}).get(s["name"], {}).get("retrieved")
        if theirs is not None and theirs != s["retrieved_frames"]:
            logger.warning(
                "%s: %s retrieved %d frames by the arrays, %d by the report",
                ds,
                s["name"],
                s["retrieved_frames"],
                theirs,
            )
    return out


# ------------------------------------------------------------------------------------------------ running
def run_prior_one(
    cfg: BenchConfig, seed: int, target: Dataset, work: Path, rerun: bool, method: str = PRIOR_METHOD
) -> dict:
    """One ``sbr_prior`` run (``method``): policy_benchmark's ``retrieve``, ``train`` and ``evaluate``, with
    the by-source accounting in place of ``run_one``'s precision against the target's labels alone."""
    run_dir, cached = prepared_run(work, target.task, method, seed, cfg.n_expert, rerun)
    if cached is not None:
        return cached
    result_file = run_dir / "result.json"
    result: dict = {"task": target.task, "method": method, "seed": seed, "n_expert": cfg.n_expert}
    ds_root, ds_repo, result["retrieve_s"] = retrieve(
        cfg, method, target.root, target.repo_id, cfg.n_expert, seed, run_dir
    )
    report = RetrievalReport.load(ds_root)
    by_source = by_source_of_run(run_dir) or []
    result["retrieval"] = {
        "retrieved_frames": sum(s["retrieved_frames"] for s in by_source),
        "output_frames": report.output["num_frames"],
        "segments": len(report.segments),
    }
    result["by_source"] = by_source
    ckpt, result["train_s"] = train(cfg, ds_repo, ds_root, None, seed, run_dir)
    result["success"], result["eval_s"] = evaluate(cfg, ckpt, target.task, run_dir)
    result_file.write_text(json.dumps(result, indent=2))
    logger.info("%s %s seed %d: success %.0f%%", target.task, method, seed, result["success"])
    return result


def run_method(
    cfg: BenchConfig,
    method: str,
    seed: int,
    target: Dataset,
    work: Path,
    rerun: bool,
    prior_method: str = PRIOR_METHOD,
) -> dict:
    """One run of any method: the prior's (``prior_method``) here, the others through policy_benchmark's
    ``run_one``."""
    if method == prior_method:
        return run_prior_one(cfg, seed, target, work, rerun, method)
    return run_one(cfg, target.task, method, seed, target.root, target.repo_id, cfg.n_expert, work, rerun)


def with_sources(result: dict, work: Path) -> dict:
    """The result with ``by_source`` (computed from its run folder when it lacks one and retrieved)."""
    if "by_source" in result or result["method"] in SOURCE_METHODS:
        return result
    run_dir = run_dir_of(work, result["task"], result["method"], result["seed"], result["n_expert"])
    by_source = by_source_of_run(run_dir)
    return result if by_source is None else {**result, "by_source": by_source}


def job_list(cfg: BenchConfig) -> list[tuple[str, int]]:
    """``(method, seed)`` of every run, seed-major (a cut-short invocation leaves complete seeds)."""
    return [(m, s) for s in cfg.seeds for m in cfg.methods]


def finished_results(cfg: BenchConfig, target: Dataset, work: Path) -> list[dict]:
    """The results of the config's runs that have a ``result.json`` (``--report-only``), in job order."""
    out = []
    for method, seed in job_list(cfg):
        f = run_dir_of(work, target.task, method, seed, cfg.n_expert) / "result.json"
        if f.exists():
            out.append(json.loads(f.read_text()))
    return out


# ----------------------------------------------------------------------------------------------- reporting
def success_values(results: list[dict], method: str) -> list[float]:
    """The method's success per training seed (one target task, so policy_benchmark's per-seed means)."""
    tasks = sorted({r["task"] for r in results if r["method"] == method})
    return per_seed_means(results, method, tasks) if len(tasks) == 1 else []


def success_table(results: list[dict], methods: list[str]) -> list[str]:
    """Rows: method; columns: success per seed and mean ± SE over seeds."""
    seeds = sorted({r["seed"] for r in results})
    header = ["method", *(f"seed {s}" for s in seeds), "mean ± SE", "runs"]
    lines = [markdown_row(header), markdown_rule(len(header))]
    for m in methods:
        by_seed = {r["seed"]: r["success"] for r in results if r["method"] == m}
        if not by_seed:
            continue
        cells = [f"{by_seed[s]:.0f}" if s in by_seed else "–" for s in seeds]
        mean = fmt_mean_se(success_values(results, m))
        lines.append(markdown_row([LABELS[m], *cells, mean, str(len(by_seed))]))
    return lines


def comparison_table(results: list[dict], pairs=COMPARISONS) -> list[str]:
    """Per pair (a, b): the gap of the means, its standard error and ``compare``'s two-SE verdict."""
    lines = [markdown_row(["comparison", "gap (points)", "SE of the gap", "verdict"]), markdown_rule(4)]
    for a, b in pairs:
        va, vb = success_values(results, a), success_values(results, b)
        if not va or not vb:
            continue
        (ma, sa), (mb, sb) = mean_se(va), mean_se(vb)
        se = "–" if sa is None or sb is None else f"{math.sqrt(sa**2 + sb**2):.1f}"
        lines.append(markdown_row([f"{LABELS[a]} vs {LABELS[b]}", f"{ma - mb:+.1f}", se, compare(va, vb)]))
    return lines


def _fmt_frac(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def source_summary_table(results: list[dict], methods: list[str]) -> list[str]:
    """Per retrieval method and source: retrieved frames, share of all retrieved and precision over seeds."""
    header = ["method", "source", "task", "retrieved frames", "share of retrieved", "precision", "recall"]
    lines = [markdown_row(header), markdown_rule(len(header))]
    for m in methods:
        runs = [r["by_source"] for r in results if r["method"] == m and r.get("by_source")]
        if not runs:
            continue
        for s in runs[0]:
            same = [x for run in runs for x in run if x["index"] == s["index"]]
            prec = [x["precision"] for x in same if not math.isnan(x["precision"])]
            recall = [x["recall"] for x in same if not math.isnan(x["recall"])]
            lines.append(
                markdown_row(
                    [
                        LABELS[m],
                        f"{s['index']} {s['name']} ({s['role']})",
                        str(s["task"]),
                        fmt_mean_se([x["retrieved_frames"] for x in same], 0),
                        fmt_mean_se([x["share"] for x in same if not math.isnan(x["share"])], 2),
                        fmt_mean_se(prec, 2) if prec else "n/a",
                        fmt_mean_se(recall, 3) if recall else "n/a",
                    ]
                )
            )
    return lines


def source_detail_table(results: list[dict], methods: list[str]) -> list[str]:
    """One row per retrieval run and source: imperfect, retrieved and useful frames, retrieved per kind."""
    header = ["method", "seed", "source", "task", "imperfect frames", "retrieved", "share"]
    header += ["useful retrieved", "precision", "recall", "retrieved per kind"]
    lines = [markdown_row(header), markdown_rule(len(header))]
    for m in methods:
        for r in (r for r in results if r["method"] == m and r.get("by_source")):
            for s in r["by_source"]:
                cells = [LABELS[m], str(r["seed"]), f"{s['index']} {s['name']}", str(s["task"])]
                cells += [str(s["imperfect_frames"]), str(s["retrieved_frames"]), _fmt_frac(s["share"])]
                cells += [str(s["useful_retrieved"]), _fmt_frac(s["precision"]), _fmt_frac(s["recall"], 3)]
                cells += [str(s.get("retrieved_per_kind", "–"))]
                lines.append(markdown_row(cells))
    return lines


def data_table(rows: list[dict]) -> list[str]:
    """The datasets: role, task, episodes, frames, expert success, generation seconds."""
    header = ["role", "task", "repo id", "episodes (expert + imperfect)", "frames", "expert success"]
    header += ["generation s"]
    lines = [markdown_row(header), markdown_rule(len(header))]
    for d in rows:
        eps = f"{d['n_expert']} + {d['n_imperfect']}" if "n_expert" in d else "not generated"
        gen = d.get("generation_s")
        cells = [d["role"], d["task"], d["repo_id"], eps, str(d.get("frames", "–"))]
        cells += [d.get("expert_success", "–"), "–" if not gen else f"{gen:.0f}"]
        lines.append(markdown_row(cells))
    return lines


def report_lines(
    cfg: BenchConfig,
    prior: PriorSpec,
    data: list[dict],
    results: list[dict],
    command: str,
    notes: list[str],
    sweep: list[dict] = (),
) -> list[str]:
    """The markdown report (``sweep``: the rows of :func:`retrieval_sweep`)."""
    methods = [m for m in cfg.methods if any(r["method"] == m for r in results)]
    seeds = sorted({r["seed"] for r in results})
    lines = [
        "# Prior-data experiment (issue 17, part 3)",
        "",
        f"Command: `{command}`",
        "",
        f"Target {cfg.tasks[0]}: {cfg.n_expert} expert + {cfg.n_imperfect} imperfect episodes (data seed "
        f"{cfg.data_seed}); prior: {prior.tasks}, {prior.n_expert} expert + {prior.n_imperfect} imperfect "
        f"episodes each (data seed {prior.data_seed}, the generator's default mix). Image size "
        f"{cfg.image_size} (0 = state only), {cfg.train_steps} training steps at batch {cfg.batch_size}, "
        f"policy flags {cfg.policy_args}, retrieve flags {cfg.retrieve_args} (defaults otherwise), "
        f"{cfg.eval_episodes} eval episodes (lerobot-eval seed 1000, the same initial states for every "
        f"method); training seeds {seeds}.",
        "",
        "## Data",
        "",
        *data_table(data),
        "",
        "## Success rate (%) on the target, mean ± standard error over training seeds",
        "",
        *success_table(results, methods),
        "",
        "A gap under two standard errors of the difference (sqrt(SE_a² + SE_b²)) is reported as "
        "*no difference*.",
        "",
        *comparison_table(results, comparisons(prior.method)),
        "",
        "## Retrieval by source",
        "",
        "Source 0 is the target's own imperfect data; 1.. are the prior datasets. Useful frames by each "
        "source's generator labels: `noisy_*` episodes, `recovery` / `detour` episodes from their hand-over "
        "on, and `expert` episodes (retrievable only in a prior dataset). Precision = useful retrieved / "
        "retrieved from that source; recall = useful retrieved / useful frames of that source; share = that "
        "source's part of all retrieved frames.",
        "",
        *source_summary_table(results, methods),
        "",
        "Per run:",
        "",
        *source_detail_table(results, methods),
        "",
        "## Retrieval with the prior at other δ (training seed 0, retrieval only, no policy)",
        "",
        "What each source gives as δ changes (`auto`: `--delta auto`, the label-free holdout criterion); the "
        "priors that gave nothing are listed on one line per δ.",
        "",
        *(sweep_table(list(sweep)) if sweep else ["Not run."]),
        "",
        "## Time per run (seconds, wall, this machine)",
        "",
        *timing_table(results),
        "",
    ]
    if notes:
        lines += ["## Notes", "", *notes, ""]
    return lines


def write_report(
    cfg: BenchConfig,
    prior: PriorSpec,
    data: list[dict],
    results: list[dict],
    results_dir: Path,
    command: str,
    notes: list[str],
    echo: bool = False,
    sweep: list[dict] = (),
) -> Path:
    """Writes ``<name>.md`` and ``<name>.json`` (raw results) into ``results_dir``; returns the .md path."""
    results_dir.mkdir(parents=True, exist_ok=True)
    v = versions()
    lines = report_lines(cfg, prior, data, results, command, notes, sweep)
    lines += ["## Versions", "", "```", json.dumps(v, indent=2), "```", ""]
    md = results_dir / f"{cfg.name}.md"
    md.write_text("\n".join(lines))
    raw = {"config": cfg.__dict__, "prior": asdict(prior), "command": command, "versions": v}
    raw |= {"data": data, "results": results, "sweep": list(sweep)}
    md.with_suffix(".json").write_text(json.dumps(raw, indent=2, default=str))
    if echo:
        print("\n".join(lines))
    return md


# ------------------------------------------------------------------------------------------------------ cli
def build_parser() -> argparse.ArgumentParser:
    """The experiment's flags (config overrides, generate-only, report-only)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="JSON config (default %(default)s).")
    p.add_argument("--seeds", nargs="+", type=int, help="Training seeds (subset of the config's).")
    p.add_argument(
        "--methods", nargs="+", help=f"Subset of {list(DEFAULT_METHODS)} (or 'sbr'), and method_variants."
    )
    p.add_argument("--train-steps", type=int)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--jobs", type=int, help="Runs (and dataset generations) side by side, one core each.")
    p.add_argument("--work-dir", help="Data and runs (default: the config's work_dir, under outputs/).")
    p.add_argument("--results-dir", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--rerun", action="store_true", help="Repeat runs whose result.json exists.")
    p.add_argument("--generate-only", action="store_true", help="Only write and check the datasets.")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="Run nothing: write the report from the finished runs (those with a result.json).",
    )
    p.add_argument("--note", action="append", default=[], help="Line added to the report's notes.")
    return p


def config_from_args(args: argparse.Namespace) -> tuple[BenchConfig, PriorSpec]:
    """``--config`` with the flags that override it; the methods checked (after ``sbr_prior`` is known)."""
    cfg, prior = load_config(args.config)
    for key in ("seeds", "train_steps", "eval_episodes", "work_dir", "jobs"):
        if getattr(args, key) is not None:
            setattr(cfg, key, getattr(args, key))
    if args.methods:
        cfg.methods = canonical_methods(args.methods)
    return cfg, prior


def work_dir(cfg: BenchConfig) -> Path:
    """The config's work folder, relative to the repository root unless absolute."""
    work = Path(cfg.work_dir)
    return work if work.is_absolute() else REPO / work


def prepare_data(
    cfg: BenchConfig, prior: PriorSpec, work: Path, datasets: list[Dataset], generate_now: bool
) -> list[dict]:
    """Generates the missing datasets (unless not ``generate_now``), checks their features; the data rows."""
    gen_file = work / "data" / GENERATION_FILE
    if generate_now:
        seconds = generate(cfg, prior, work, cfg.jobs)
    else:
        seconds = json.loads(gen_file.read_text()) if gen_file.exists() else {}
    present = [d for d in datasets if (d.root / "meta" / "info.json").exists()]
    if present and present[0].role == "target":
        bad = feature_mismatches(present[0].root, [d.root for d in present[1:]])
        if bad:
            raise SystemExit("Prior datasets whose features differ from the target's:\n" + "\n".join(bad))
        logger.info("features of %d prior dataset(s) match the target's", len(present) - 1)
    rows = data_rows(datasets, seconds)
    for d in rows:
        logger.info("%s %s: expert success %s", d["role"], d["task"], d.get("expert_success"))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Generates the data, runs the grid (or only reports), writes the report."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    args = build_parser().parse_args(argv)
    cfg, prior = config_from_args(args)
    work = work_dir(cfg)
    datasets = datasets_of(cfg, prior, work)
    register_prior_method([d for d in datasets if d.role == "prior"], prior.method, cfg.tasks[0])
    check_methods(cfg.methods)
    cfg.method_variants = {**cfg.method_variants, prior.method: RETRIEVAL_METHODS[prior.method]}
    argv_used = sys.argv[1:] if argv is None else argv
    command = shlex.join([sys.executable, "-m", "benchmarks.prior_experiment", *argv_used])
    t0 = time.time()
    data = prepare_data(cfg, prior, work, datasets, generate_now=not args.report_only)
    if args.generate_only:
        print("\n".join(data_table(data)))
        return 0
    target = datasets[0]
    results_dir, notes = Path(args.results_dir), list(args.note)

    def report(results: list[dict], echo: bool = False, sweep: list[dict] = ()) -> None:
        results = [with_sources(r, work) for r in results]
        write_report(cfg, prior, data, results, results_dir, command, notes, echo, sweep)

    if args.report_only:
        results, failures = finished_results(cfg, target, work), []
        logger.info("--report-only: %d finished runs in %s", len(results), work)
    else:
        run = lambda method, seed: run_method(  # noqa: E731
            cfg, method, seed, target, work, args.rerun, prior.method
        )
        results, failures = run_parallel(job_list(cfg), run, cfg.jobs, report)
    priors = [d for d in datasets if d.role == "prior"]
    sweep = retrieval_sweep(cfg, prior, target, priors, work, run=not args.report_only)
    notes.append(f"Wall time of this invocation: {time.time() - t0:.0f} s.")
    notes += [f"Failed run: {f.splitlines()[0]}" for f in failures]
    report(results, echo=True, sweep=sweep)
    if failures:
        raise SystemExit(f"{len(failures)} run(s) failed; the report holds the others. First: {failures[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
