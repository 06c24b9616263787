"""Paper-regime benchmark (issue 28): SBR where the paper says it works, with the paper's own protocol.

Regimes (``regime`` in the config):

- ``maze``: D4RL maze2d-style navigation on PointMaze (``lerobot-sbr make-dataset pointmaze``): N_e planner
  experts to the maze's goal and random-goal planner episodes. Scored by D4RL's normalised score
  (:mod:`lerobot_sbr.sim.pointmaze_eval`).
- ``cloned``: MetaWorld with D4RL-style "cloned" imperfect data (``make-dataset metaworld --mix cloned``).
  Scored by the success rate.

For each task, method and training seed:

1. the dataset is generated once per task (``make-dataset``, data seed ``data_seed``);
2. a retrieval method runs ``lerobot-sbr retrieve`` (the real command, its training seed as ``--seed``);
3. a trainer trains on the experts (BC-exp), the whole source (BC-all) or the retrieval output (its
   ``sbr.weight``), the same number of steps for every method (chosen on BC-exp's tuning seeds:
   ``*_tune.json``): ``trainer: mlp`` is the paper's protocol (a three-layer perceptron, weighted BC,
   :mod:`benchmarks.mlp_protocol`), ``trainer: baku`` is ``baku_sbr`` through ``lerobot-train``
   (:mod:`benchmarks.baku_protocol`);
4. the policy is evaluated on ``eval_episodes`` fixed episodes at each step count of ``eval_at`` and at the
   last.

Results (table of mean ± standard error over seeds with verdicts, the paper's rows beside them, raw JSON,
a bar plot with one dot per seed, the command and the versions) go to ``--results-dir``. A gap under two
standard errors of the difference is "no difference". Runs are cached in the work folder (``result.json``).

Example::

    OMP_NUM_THREADS=1 python benchmarks/paper_benchmark.py --config configs/benchmark/paper_maze.json --jobs 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import run_parallel, set_env_defaults  # noqa: E402

set_env_defaults()

import numpy as np  # noqa: E402

from benchmarks.mlp_protocol import MLPConfig, load_frames, train_mlp  # noqa: E402
from benchmarks.paper_report import write_report  # noqa: E402
from benchmarks.policy_benchmark import BIN, run_cmd  # noqa: E402
from lerobot_sbr.constants import REPORT_NAME  # noqa: E402
from lerobot_sbr.errors import SBRError  # noqa: E402
from lerobot_sbr.sim.make_dataset_config import data_settings, dotted_args  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

# Method -> extra `lerobot-sbr retrieve` flags; None trains on the source (BC-exp: its experts only).
METHODS: dict[str, list[str] | None] = {
    "bc_exp": None,
    "bc_all": None,
    "ilid": ["--method", "ilid"],
    "sbr": [],  # every retrieval default
    "sbr_none": ["--encoder", "none"],
    "sbr_auto": ["--delta", "auto"],
}


# The make-dataset keys the benchmark sets itself (not in a config's "data"), with the config key that does.
_COMMON_SET_HERE = {
    "generator.n_expert": "n_expert",
    "generator.n_imperfect": "n_imperfect",
    "seed": "data_seed",
    "output": "work_dir",
}
DATA_SET_HERE = {
    "maze": {"generator.maze": "tasks", **_COMMON_SET_HERE},
    "cloned": {"generator.task": "tasks", **_COMMON_SET_HERE},
}


@dataclass
class PaperConfig:
    """One benchmark run's settings (``configs/benchmark/paper_*.json``; unknown keys are refused)."""

    name: str
    regime: str  # maze | cloned
    tasks: list[str]
    comment: str = ""
    n_expert: int = 5
    n_imperfect: int = 100
    data_seed: int = 0
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    trainer: str = "mlp"  # mlp: the paper's MLP inside the benchmark | baku: baku_sbr through lerobot-train
    mlp: dict = field(default_factory=dict)
    baku: dict = field(default_factory=dict)  # steps, batch_size, policy_args (lerobot-train flags)
    eval_at: list[int] = field(default_factory=list)  # earlier step counts also evaluated
    report_steps: int | None = None  # the step count the tables report (default mlp.steps)
    eval_episodes: int = 50
    eval_seed: int = 1000
    # More make-dataset settings, as a part of its config tree, e.g. {"generator": {"mix": ["cloned"],
    # "image_size": 0}} (checked on load; the kind, task/maze, counts, seed and output are the benchmark's)
    data: dict = field(default_factory=dict)
    data_args: list[str] = field(default_factory=list)  # more make-dataset flags (the older spelling)
    work_dir: str = "outputs/paper_benchmark"
    jobs: int = 1  # runs side by side in threads; start processes with disjoint --seeds instead

    @classmethod
    def load(cls, path: str | Path) -> PaperConfig:
        data = json.loads(Path(path).read_text())
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise SystemExit(f"{path}: unknown keys {unknown}; known: {sorted(known)}")
        cfg = cls(**data)
        bad = [m for m in cfg.methods if m not in METHODS]
        if bad or cfg.regime not in ("maze", "cloned") or cfg.trainer not in ("mlp", "baku"):
            raise SystemExit(
                f"{path}: unknown methods {bad}, regime {cfg.regime!r} or trainer {cfg.trainer!r}"
            )
        try:
            cfg.data = data_settings(cfg.data, cfg.kind, DATA_SET_HERE[cfg.regime], f"{path}: 'data'")
        except SBRError as e:
            raise SystemExit(str(e)) from None
        return cfg

    @property
    def kind(self) -> str:
        """The make-dataset generator of the regime."""
        return "pointmaze" if self.regime == "maze" else "metaworld"

    @property
    def mlp_config(self) -> MLPConfig:
        return MLPConfig(**self.mlp)

    @property
    def final_steps(self) -> int:
        """The trainer's last step count."""
        return int(self.baku["steps"]) if self.trainer == "baku" else self.mlp_config.steps


def data_root(cfg: PaperConfig, task: str) -> tuple[Path, str]:
    """The task's generated dataset (made on first use) and its repo id."""
    work = REPO / cfg.work_dir
    name = f"{task}_e{cfg.n_expert}_i{cfg.n_imperfect}_s{cfg.data_seed}"
    root, repo = work / "data" / name, f"lerobot_sbr/paper_{name.replace('-', '_')}"
    if (root / "meta" / "info.json").exists():
        return root, repo
    kind = ["pointmaze", "--maze", task] if cfg.regime == "maze" else ["metaworld", "--task", task]
    cmd = [str(BIN / "lerobot-sbr"), "make-dataset", *kind, "--n-expert", str(cfg.n_expert)]
    cmd += ["--n-imperfect", str(cfg.n_imperfect), "--seed", str(cfg.data_seed), "--out", str(root)]
    cmd += ["--repo-id", repo, "--force", *dotted_args(cfg.data), *cfg.data_args]
    run_cmd(cmd, work / "logs" / f"make_{name}.log")
    return root, repo


def retrieve(cfg: PaperConfig, method: str, src: tuple[Path, str], seed: int, run_dir: Path) -> Path:
    """Runs `lerobot-sbr retrieve` for ``method`` (once: a finished output is reused)."""
    out = run_dir / "dataset"
    if (out / REPORT_NAME).exists():
        return out
    root, repo = src
    cmd = [str(BIN / "lerobot-sbr"), "retrieve", "--repo-id", repo, "--root", str(root)]
    cmd += ["--expert-episodes", f"0-{cfg.n_expert - 1}", *METHODS[method], "--seed", str(seed)]
    cmd += ["--output-root", str(out), "--output-repo-id", f"{repo}_{method}_s{seed}", "--force"]
    run_cmd([*cmd, "--no-progress"], run_dir / "retrieve.log")
    return out


def state_keys(cfg: PaperConfig) -> list[str]:
    """The policy's input features."""
    if cfg.regime == "maze":
        return ["observation.state"]
    return ["observation.state", "observation.environment_state"]


def evaluator(cfg: PaperConfig, task: str):
    """``policy -> (score, extra)`` of the regime, for a policy with ``act(state)`` (and maybe ``reset()``);
    maze references are measured once per task."""
    if cfg.regime == "maze":
        from lerobot_sbr.sim.pointmaze_eval import evaluate_policy, reference_returns

        refs = reference_returns(task, cfg.eval_episodes, cfg.eval_seed)

        def maze(policy):
            reset = getattr(policy, "reset", None)
            s = evaluate_policy(task, policy.act, cfg.eval_episodes, cfg.eval_seed, refs, reset)
            return s.score, {"return": s.mean_return, "reached_pct": s.success, "refs": list(refs)}

        return maze
    from benchmarks.metaworld_mlp_eval import evaluate_mlp

    return lambda policy: (evaluate_mlp(task, policy, cfg.eval_episodes, cfg.eval_seed), {})


def training_data(cfg: PaperConfig, method: str, src: tuple[Path, str], seed: int, run_dir: Path):
    """(repo id, root, episodes or None, retrieval report or None) of the data ``method`` trains on."""
    root, repo = src
    if METHODS[method] is None:
        return repo, root, list(range(cfg.n_expert)) if method == "bc_exp" else None, None
    out = retrieve(cfg, method, src, seed, run_dir)
    return f"{repo}_{method}_s{seed}", out, None, json.loads((out / REPORT_NAME).read_text())


def retrieval_summary(report: dict | None) -> dict | None:
    """Retrieved frames, segments, δ and radius of a retrieval report (None for source methods)."""
    if report is None:
        return None
    search = report.get("search") or {}
    delta, entry = next(iter(search.items()), (None, {}))
    return {
        "delta": delta,
        "radius": entry.get("radius"),
        "retrieved_frames": entry.get("num_retrieved"),
        "segments": len(report.get("segments", [])),
        "output_frames": report.get("output", {}).get("num_frames"),
        "delta_selection": report.get("delta_selection"),
    }


def mlp_scores(cfg: PaperConfig, frames, seed: int, evaluate) -> tuple[dict, dict]:
    """Scores (and extras) of the MLP trainer at each evaluated step count."""
    scores, extras = {}, {}
    for steps, policy in sorted(train_mlp(frames, cfg.mlp_config, seed, eval_at=cfg.eval_at).items()):
        scores[str(steps)], extras[str(steps)] = evaluate(policy)
    return scores, extras


def baku_scores(cfg: PaperConfig, task: str, data: tuple, seed: int, run_dir: Path, evaluate) -> tuple:
    """Scores (and extras) of ``baku_sbr`` trained by ``lerobot-train``, at each saved step count: on
    PointMaze through :class:`~benchmarks.lerobot_policy_runner.LeRobotStatePolicy`, on MetaWorld by
    ``lerobot-eval --env.type=sbr_metaworld``."""
    from benchmarks.baku_protocol import evaluate_metaworld, train_baku

    scores, extras = {}, {}
    for steps, ckpt in train_baku(cfg, *data[:3], seed, run_dir).items():
        if cfg.regime == "maze":
            from benchmarks.lerobot_policy_runner import LeRobotStatePolicy
            from lerobot_sbr.sim.pointmaze_data import TASK_TEXT

            runner = LeRobotStatePolicy(ckpt, TASK_TEXT.format(maze=task))
            scores[str(steps)], extras[str(steps)] = evaluate(runner)
        else:
            scores[str(steps)], extras[str(steps)] = evaluate_metaworld(
                cfg, ckpt, task, run_dir / f"eval{steps}"
            )
    return scores, extras


def run_one(cfg: PaperConfig, task: str, method: str, seed: int, evaluators: dict) -> dict:
    """One (task, method, seed): train, evaluate at each step count, cache ``result.json``."""
    run_dir = REPO / cfg.work_dir / "runs" / task / method / f"seed{seed}"
    cached = run_dir / "result.json"
    if cached.exists():
        return json.loads(cached.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    data = training_data(cfg, method, data_root(cfg, task), seed, run_dir)
    frames = load_frames(*data[:2], state_keys(cfg), data[2])
    t1 = time.time()
    if cfg.trainer == "baku":
        scores, extras = baku_scores(cfg, task, data, seed, run_dir, evaluators[task])
    else:
        scores, extras = mlp_scores(cfg, frames, seed, evaluators[task])
    result = {"task": task, "method": method, "seed": seed, "trainer": cfg.trainer}
    result |= {"score": scores[str(cfg.final_steps)], "scores_by_steps": scores, "eval_extra": extras}
    result |= {"train_frames": int((frames.weights > 0).sum()), "retrieval": retrieval_summary(data[3])}
    result |= {"retrieve_s": t1 - t0, "train_and_eval_s": time.time() - t1}
    cached.write_text(json.dumps(result, indent=2))
    print(f"  {task} {method} seed {seed}: score {result['score']:.1f}", flush=True)
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", required=True, help="configs/benchmark/paper_*.json")
    p.add_argument("--tasks", nargs="+", help="A subset of the config's tasks.")
    p.add_argument("--methods", nargs="+", help="A subset of the config's methods.")
    p.add_argument("--seeds", nargs="+", type=int, help="A subset of the config's seeds.")
    p.add_argument("--jobs", type=int, help="Runs side by side (default: the config's).")
    p.add_argument("--report-only", action="store_true", help="Write the report from the cached runs.")
    p.add_argument(
        "--resume-from",
        help="A committed results JSON (benchmarks/results/paper_*.json): its runs are written into the work "
        "folder's cache first (never over a cached run), so a fresh clone continues a partial grid.",
    )
    p.add_argument("--results-dir", default=str(REPO / "benchmarks" / "results"))
    return p


def cached_results(cfg: PaperConfig) -> list[dict]:
    """Every finished run of the config's work folder (all tasks, methods and seeds)."""
    runs = REPO / cfg.work_dir / "runs"
    return [json.loads(p.read_text()) for p in sorted(runs.glob("*/*/seed*/result.json"))]


def resume_from(cfg: PaperConfig, results_json: Path) -> int:
    """Write the runs of a results JSON into the cache where none is cached; returns how many were written.

    Refused (exit 2) when the file's config is not this config: its runs would not be this grid's."""
    saved = json.loads(results_json.read_text())
    if saved.get("config", {}).get("name") != cfg.name or saved["config"].get("data_seed") != cfg.data_seed:
        message = f"error: {results_json} holds runs of another config; pass the one this config wrote"
        print(message, file=sys.stderr)
        raise SystemExit(2)
    written = 0
    for run in saved["results"]:
        run_dir = REPO / cfg.work_dir / "runs" / run["task"] / run["method"] / f"seed{run['seed']}"
        if not (run_dir / "result.json").exists():
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "result.json").write_text(json.dumps(run, indent=2))
            written += 1
    return written


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = PaperConfig.load(args.config)
    if args.resume_from:
        print(f"Resumed {resume_from(cfg, Path(args.resume_from))} runs from {args.resume_from}", flush=True)
    command = "python benchmarks/paper_benchmark.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if not args.report_only:
        tasks = args.tasks or cfg.tasks
        for task in tasks:
            data_root(cfg, task)  # generated once, before runs go side by side
        evaluators = {task: evaluator(cfg, task) for task in tasks}
        seeds, methods = args.seeds or cfg.seeds, args.methods or cfg.methods
        jobs = [(t, m, s) for s in seeds for t in tasks for m in methods]  # a partial grid has every task
        _, failures = run_parallel(
            jobs, lambda t, m, s: run_one(cfg, t, m, s, evaluators), args.jobs or cfg.jobs
        )
        for failure in failures:
            print("FAILED:", failure.splitlines()[0], flush=True)
    results = [r for r in cached_results(cfg) if r["task"] in cfg.tasks and r["method"] in cfg.methods]
    steps = str(cfg.report_steps or cfg.final_steps)
    results = [r | {"score": r["scores_by_steps"][steps]} for r in results if steps in r["scores_by_steps"]]
    path = write_report(cfg, results, Path(args.results_dir), command)
    print(f"Report: {path}")
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    raise SystemExit(main())
