"""Policy benchmark (issue 7): SBR against BC on expert data, BC on all data and an ILID-style baseline.

Everything goes through the real command-line pipeline, in subprocesses:

1. ``lerobot-sbr make-dataset metaworld`` writes the mixed-quality dataset of each task (once per task);
2. ``lerobot-sbr retrieve`` (SBR with an encoder, or ``--method ilid``) writes the training dataset of each
   retrieval method and training seed;
3. ``lerobot-train --policy.type=baku_sbr`` trains the same policy config for every method
   (BC-exp: the source restricted to the expert episodes with ``--dataset.episodes``; BC-all: the whole
   source; SBR / ILID: the retrieval output, with its ``sbr.weight`` column);
4. ``lerobot-eval --env.type=sbr_metaworld`` measures the success rate (``eval_info.json``).

Retrieval precision / recall are computed from ``sbr_frames.npz`` against the generator's episode labels
(``meta/metaworld_labels.json``): a frame of an imperfect episode is *useful* when it comes from a
``noisy_*`` episode or from a ``recovery`` or ``detour`` episode at or after its hand-over to the expert;
frames of ``random``, ``wrong_goal`` and ``failed_grasp`` episodes and the prefixes of ``recovery`` (random)
and ``detour`` (another goal) are not.

Results (markdown table of mean ± standard error over seeds, raw JSON, a PNG plot, the command and the
versions) go to ``--results-dir`` (default ``benchmarks/results``). A gap under two standard errors of the
difference is reported as no difference.

Examples::

    # the whole grid of the issue (3 tasks, 5 seeds, all methods, the N_e sweep); hours of CPU
    python benchmarks/policy_benchmark.py --config configs/benchmark/state_full.json
    # what fits a CPU time box
    python benchmarks/policy_benchmark.py --config configs/benchmark/state_small.json
    # a 2-minute smoke run of the pipeline
    python benchmarks/policy_benchmark.py --config configs/benchmark/state_tiny.json

Runs are cached: a run whose ``result.json`` exists in the work folder is not repeated (``--rerun`` repeats).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

if __package__ in (None, ""):  # run as a script: the repository root holds the `benchmarks` package
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from benchmarks.common import markdown_row, markdown_rule, run_parallel, set_env_defaults  # noqa: E402
from lerobot_sbr.constants import REPORT_NAME  # noqa: E402
from lerobot_sbr.datasets.retrieval_output import RetrievalArrays, RetrievalReport  # noqa: E402
from lerobot_sbr.errors import SBRError  # noqa: E402
from lerobot_sbr.retrieve.config import RetrieveConfig  # noqa: E402
from lerobot_sbr.sim.make_dataset_config import data_settings, dotted_args  # noqa: E402
from lerobot_sbr.sim.metaworld_data import LABELS_FILE  # noqa: E402
from lerobot_sbr.versions import package_versions  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent

# Method name -> extra `lerobot-sbr retrieve` flags (None: no retrieval, trains on the source dataset).
RETRIEVAL_METHODS: dict[str, list[str]] = {
    "sbr_world_model": ["--encoder", "world_model"],
    "sbr_autoencoder": ["--encoder", "autoencoder"],
    "sbr_none": ["--encoder", "none"],
    "ilid": ["--method", "ilid"],
    # A control, not a method: SBR's output (defaults) trained on its expert episodes alone, so it shares
    # SBR's dataset stats but none of its retrieved frames.
    "sbr_expert_part": ["--encoder", "world_model"],
}
EXPERT_PART_METHODS = ("sbr_expert_part",)
SOURCE_METHODS = ("bc_exp", "bc_all", "bc_exp_own")
VERSION_PACKAGES = ("lerobot", "torch", "numpy", "metaworld", "mujoco", "lerobot_policy_sbr")
ALL_METHODS = (*SOURCE_METHODS, *RETRIEVAL_METHODS)
# The grid; bc_exp_own and the sbr_expert_part control on request.
DEFAULT_METHODS = ("bc_exp", "bc_all", *(m for m in RETRIEVAL_METHODS if m not in EXPERT_PART_METHODS))
LABELS = {
    "bc_exp": "BC-exp",
    "bc_all": "BC-all",
    "bc_exp_own": "BC-exp (experts-only dataset, its own stats)",
    "sbr_world_model": "SBR (world model)",
    "sbr_autoencoder": "SBR (autoencoder)",
    "sbr_none": "SBR (no encoder)",
    "ilid": "ILID-style",
    "sbr_expert_part": "SBR's output, its expert episodes alone (control)",
}


# ---------------------------------------------------------------------------------------------- statistics
def mean_se(values: list[float]) -> tuple[float, float | None]:
    """Mean and standard error of the mean (sample std / sqrt(n)); SE is None for fewer than 2 values."""
    if not values:
        return math.nan, None
    arr = np.asarray(values, dtype=float)
    if len(arr) < 2:
        return float(arr.mean()), None
    return float(arr.mean()), float(arr.std(ddof=1) / math.sqrt(len(arr)))


def gap_se(a: list[float], b: list[float]) -> tuple[float, float | None]:
    """mean(a) - mean(b) and its standard error sqrt(se_a² + se_b²) (None when either has one value)."""
    (ma, sa), (mb, sb) = mean_se(a), mean_se(b)
    return ma - mb, None if sa is None or sb is None else math.sqrt(sa**2 + sb**2)


def compare(a: list[float], b: list[float]) -> str:
    """Verdict on mean(a) - mean(b): 'better' / 'worse' when the gap is at least two standard errors of the
    difference (sqrt(se_a² + se_b²)), 'no difference' under that, 'n/a' without standard errors."""
    gap, se = gap_se(a, b)
    if se is None:
        return "n/a (1 seed)"
    if se == 0:
        return "no difference" if gap == 0 else ("better" if gap > 0 else "worse")
    if abs(gap) < 2 * se:
        return "no difference"
    return "better" if gap > 0 else "worse"


def fmt_mean_se(values: list[float], digits: int = 1) -> str:
    m, s = mean_se(values)
    if math.isnan(m):
        return "–"
    return f"{m:.{digits}f}" if s is None else f"{m:.{digits}f} ± {s:.{digits}f}"


# ----------------------------------------------------------------------------------- retrieval vs labels
def useful_frame_mask(labels: dict, episode_index: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """Per frame: whether it is useful according to the generator's labels (see the module docstring)."""
    by_ep = {e["episode_index"]: e for e in labels["episodes"]}
    out = np.zeros(len(episode_index), dtype=bool)
    for i, (ep, fr) in enumerate(zip(episode_index.tolist(), frame_index.tolist(), strict=True)):
        e = by_ep[ep]
        kind = e["kind"]
        if kind.startswith("noisy_"):
            out[i] = True
        elif kind in ("recovery", "detour"):
            out[i] = fr >= int(e.get("handover_frame", 0))
    return out


def retrieval_quality(output_root: str | Path, labels: dict) -> dict:
    """Precision / recall of the retrieved imperfect frames against the labels, and counts per kind."""
    z = RetrievalArrays.load(output_root)
    rows = z.imperfect_rows
    ep = z.episode_index[rows]
    fr = z.frame_index[rows]
    return precision_recall(z.step >= 0, ep, fr, labels) | {
        "radius": float(z.radius),
        "delta": float(z.delta),
    }


def precision_recall(retrieved: np.ndarray, ep: np.ndarray, fr: np.ndarray, labels: dict) -> dict:
    """Precision = useful retrieved / retrieved; recall = useful retrieved / useful imperfect frames."""
    useful = useful_frame_mask(labels, ep, fr)
    n_ret = int(retrieved.sum())
    tp = int((retrieved & useful).sum())
    kinds = {e["episode_index"]: e["kind"] for e in labels["episodes"]}
    per_kind: dict[str, int] = {}
    for e in ep[retrieved].tolist():
        per_kind[kinds[e]] = per_kind.get(kinds[e], 0) + 1
    return {
        "retrieved_frames": n_ret,
        "useful_frames": int(useful.sum()),
        "imperfect_frames": len(retrieved),
        "precision": tp / n_ret if n_ret else math.nan,
        "recall": tp / int(useful.sum()) if useful.any() else math.nan,
        "retrieved_per_kind": dict(sorted(per_kind.items())),
    }


def delta_sweep(
    output_root: str | Path,
    labels: dict,
    deltas: list[float],
    k: int = 10,
    modes: tuple[str, ...] = ("trace", "literal"),
) -> list[dict]:
    """Re-runs the backward search on a retrieve run's saved latents (``sbr_frames.npz`` of
    ``output_root``) for other δ and search modes, and scores each against the labels. No world-model
    training: milliseconds per setting."""
    from lerobot_sbr.engine.search import SearchConfig, backward_search

    z = RetrievalArrays.load(output_root)
    rows = z.imperfect_rows
    z_e = z.latents[z.is_expert]
    z_o = z.latents[rows]
    ep = z.episode_index[rows]
    fr = z.frame_index[rows]
    out = []
    for mode in modes:
        for d in deltas:
            res = backward_search(z_e, z_o, ep, SearchConfig(delta=d, k=k, mode=mode))
            q = precision_recall(res.step >= 0, ep, fr, labels)
            out.append({"mode": mode, "delta": d, "k": k, "radius": float(res.radius), **q})
    return out


# ------------------------------------------------------------------------------------------ configuration
@dataclass
class BenchConfig:
    """The grid and the scale. Every field is a key of the JSON config; flags override some of them."""

    name: str = "state"
    tasks: list[str] = field(default_factory=lambda: ["pick-place-v3", "push-v3", "assembly-v3"])
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    methods: list[str] = field(default_factory=lambda: list(DEFAULT_METHODS))
    n_expert: int = 20
    n_imperfect: int = 100
    data_seed: int = 0
    mix: list[str] | None = None  # make-dataset --mix (imperfect kinds); None: the generator's default
    image_size: int = 0  # 0: state only; > 0: cameras (the GPU variant)
    cameras: list[str] | None = None
    image_features: str = "none"  # retrieve --image-features (scratch / r3m18 for the image variant)
    retrieve_args: list[str] = field(default_factory=list)  # extra flags for every retrieve (δ, K, γ, ...)
    train_steps: int = 5000
    batch_size: int = 64
    policy_args: list[str] = field(default_factory=list)  # e.g. ["--policy.n_layers=4"]
    eval_episodes: int = 50
    # lerobot-eval --eval.batch_size: envs stepped together (same seeds, so the same initial states)
    eval_batch_size: int = 1
    eval_seed: int = 1000  # lerobot-eval --seed (its default): episode i starts from seed eval_seed + i
    device: str = "cpu"
    # N_e sweep (paper Table III): BC-exp and SBR on one task with 5/10/20 experts, fixed imperfect set.
    sweep_task: str | None = "pick-place-v3"
    sweep_n_expert: list[int] = field(default_factory=lambda: [5, 10, 20])
    sweep_methods: list[str] = field(default_factory=lambda: ["bc_exp", "sbr_world_model"])
    run_sweep: bool = True
    work_dir: str = "outputs/policy_benchmark"
    jobs: int = 1  # runs side by side; one core each (OMP_NUM_THREADS=1)
    # Extra retrieval methods, name -> retrieve flags, e.g. {"sbr_none_d0.9": ["--encoder", "none",
    # "--delta", "0.9"]}: the variants method.md invites (δ, K, γ, --search literal, ...).
    method_variants: dict[str, list[str]] = field(default_factory=dict)
    # Method -> its own training seeds (a subset of ``seeds``), e.g. fewer seeds for the side methods.
    method_seeds: dict[str, list[int]] = field(default_factory=dict)
    # Methods whose retrieve flags were removed (issue 27), name -> why: their committed runs stay in the
    # results and the report, their flags stay in method_variants as the record, and they never run again.
    removed_methods: dict[str, str] = field(default_factory=dict)
    # More make-dataset settings, as a part of its config tree, e.g. {"generator": {"mix": ["random"],
    # "image_size": 64, "cameras": ["corner2"]}}; mix, image_size and cameras given here fill those keys.
    data: dict = field(default_factory=dict)

    def seeds_of(self, method: str) -> list[int]:
        """The training seeds ``method`` runs with: its ``method_seeds`` entry, else ``seeds``."""
        return self.method_seeds.get(method, self.seeds)

    @classmethod
    def load(cls, path: str | None) -> BenchConfig:
        if not path:
            return cls()
        values = json.loads(Path(path).read_text())
        known = set(cls.__dataclass_fields__)
        unknown = set(values) - known - {"comment"}
        if unknown:
            raise SystemExit(f"{path}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
        values.pop("comment", None)
        cfg = cls(**values)
        cfg._take_data_settings(path)
        for name, flags in cfg.method_variants.items():
            if name in ALL_METHODS:
                raise SystemExit(f"method_variants: {name!r} is a built-in method name.")
            _check_variant(path, name, flags, cfg.removed_methods.get(name))
            RETRIEVAL_METHODS[name] = list(flags)
            LABELS[name] = f"{name} ({' '.join(flags)})" + (
                " [removed]" if name in cfg.removed_methods else ""
            )
        if cfg.retrieve_args:
            _check_variant(path, "retrieve_args", cfg.retrieve_args, None)
        bad = sorted(set(cfg.removed_methods) - set(cfg.method_variants))
        if bad:
            raise SystemExit(f"{path}: removed_methods {bad} are not in method_variants (their record).")
        known_methods = (*SOURCE_METHODS, *RETRIEVAL_METHODS)
        bad = [m for m in cfg.methods + cfg.sweep_methods if m not in known_methods]
        if bad:
            raise SystemExit(f"Unknown methods {bad}; choose from {list(known_methods)}.")
        bad = [m for m in cfg.method_seeds if m not in known_methods]
        if bad:
            raise SystemExit(f"method_seeds: unknown methods {bad}; choose from {list(known_methods)}.")
        return cfg

    def _take_data_settings(self, path: str) -> None:
        """Checks ``data`` against the make-dataset tree and moves mix, image_size and cameras from it
        into those keys (so the data folder and the env follow them as before)."""
        where = f"{path}: 'data'"
        try:
            self.data = data_settings(self.data, "metaworld", DATA_SET_HERE, where)
        except SBRError as e:
            raise SystemExit(str(e)) from None
        generator = self.data.get("generator", {})
        for key in ("mix", "image_size", "cameras"):
            if key not in generator:
                continue
            if getattr(self, key) != BenchConfig.__dataclass_fields__[key].default:
                raise SystemExit(f"{where}: generator.{key} and {key!r} are both given; keep one.")
            setattr(self, key, generator.pop(key))


# The make-dataset keys the benchmark sets itself (not in a config's "data"), with the config key that does.
DATA_SET_HERE = {
    "generator.task": "tasks",
    "generator.n_expert": "n_expert",
    "generator.n_imperfect": "n_imperfect",
    "seed": "data_seed",
    "output": "work_dir",
}


def _check_variant(path: str, name: str, flags: list[str], removed: str | None) -> None:
    """A method variant's retrieve flags parse (or, for a method in ``removed_methods``, no longer do)."""
    from lerobot_sbr.retrieve.command import parse_config

    try:
        parse_config([str(f) for f in flags])
    except SBRError as e:
        if removed is None:
            raise SystemExit(
                f"{path}: method_variants {name!r}: {e} Mark it in removed_methods (name -> why) to keep its "
                "committed runs."
            ) from None
        return
    if removed is not None:
        raise SystemExit(f"{path}: removed_methods {name!r}: its flags {flags} still work; unmark it.")


def drop_removed(cfg: BenchConfig, jobs: list[tuple[str, tuple]], work: Path) -> list[tuple[str, tuple]]:
    """``jobs`` without the runs of removed methods that have no result (they cannot run any more)."""
    kept = []
    for kind, job in jobs:
        method = job[2]
        if method in cfg.removed_methods and not (run_dir_of(work, *run_key(job)) / "result.json").exists():
            print(f"skipped {run_key(job)}: {method} was removed ({cfg.removed_methods[method]})", flush=True)
            continue
        kept.append((kind, job))
    return kept


# ------------------------------------------------------------------------------------------------ running
def _env() -> dict:
    """The environment of the pipeline's subprocesses: offline, one thread, no wandb."""
    return dict(set_env_defaults(dict(os.environ), MKL_NUM_THREADS="1", WANDB_MODE="disabled"))


def run_cmd(cmd: list[str], log: Path) -> float:
    """Runs a command, its output into ``log``; returns wall seconds; raises with the log tail on failure."""
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    print("$ " + shlex.join(cmd), flush=True)
    with log.open("w") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=_env(), cwd=REPO)
    seconds = time.time() - t0
    if proc.returncode != 0:
        tail = "\n".join(log.read_text().splitlines()[-30:])
        raise RuntimeError(
            f"command failed ({proc.returncode}) after {seconds:.0f}s: {shlex.join(cmd)}\n{tail}"
        )
    print(f"  done in {seconds:.0f}s", flush=True)
    return seconds


def repo_id(task: str, n_expert: int) -> str:
    return f"lerobot_sbr/bench_{task}_e{n_expert}"


def make_data(cfg: BenchConfig, task: str, work: Path, generate: bool = True) -> tuple[Path, float]:
    mix = f"_m{'-'.join(cfg.mix)}" if cfg.mix else ""
    root = work / "data" / f"{task}_e{cfg.n_expert}_i{cfg.n_imperfect}_s{cfg.data_seed}{mix}"
    if not generate or (root / LABELS_FILE).exists():
        return root, 0.0
    cmd = [str(BIN / "lerobot-sbr"), "make-dataset", "metaworld", "--task", task]
    if cfg.mix:
        cmd += ["--mix", ",".join(cfg.mix)]
    cmd += ["--n-expert", str(cfg.n_expert), "--n-imperfect", str(cfg.n_imperfect)]
    cmd += ["--image-size", str(cfg.image_size), "--out", str(root), "--seed", str(cfg.data_seed), "--force"]
    cmd += ["--repo-id", repo_id(task, cfg.n_expert)]
    if cfg.cameras:
        cmd += ["--cameras", *cfg.cameras]
    cmd += dotted_args(cfg.data)
    return root, run_cmd(cmd, work / "logs" / f"make_{task}.log")


def subset_experts(src_root: Path, src_repo: str, n_full: int, n_keep: int, work: Path) -> tuple[Path, str]:
    """The source without expert episodes n_keep..n_full-1 (same imperfect set), labels remapped."""
    return without_episodes(src_root, src_repo, list(range(n_keep, n_full)), f"keep{n_keep}", work)


def experts_only(src_root: Path, src_repo: str, n_expert: int, n_total: int, work: Path) -> tuple[Path, str]:
    """The source's expert episodes alone, as a dataset of its own (so its stats are the experts')."""
    return without_episodes(src_root, src_repo, list(range(n_expert, n_total)), "experts", work)


def without_episodes(
    src_root: Path, src_repo: str, drop: list[int], suffix: str, work: Path
) -> tuple[Path, str]:
    """A copy of the source without episodes ``drop`` (LeRobot's ``delete_episodes``, which recomputes the
    stats from the kept episodes), its labels remapped; made once."""
    out = work / "data" / f"{src_root.name}_{suffix}"
    new_repo = f"{src_repo}_{suffix}"
    if (out / LABELS_FILE).exists():
        return out, new_repo
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(src_repo, root=src_root)
    delete_episodes(ds, episode_indices=drop, output_dir=out, repo_id=new_repo)
    labels = json.loads((src_root / LABELS_FILE).read_text())
    kept = [e for e in labels["episodes"] if e["episode_index"] not in set(drop)]
    for new_i, e in enumerate(kept):
        e["source_episode_index"] = e["episode_index"]
        e["episode_index"] = new_i
    labels["episodes"] = kept
    labels["subset_of"] = str(src_root)
    (out / LABELS_FILE).write_text(json.dumps(labels, indent=2))
    return out, new_repo


def retrieve(cfg, method, src_root, src_repo, n_expert, seed, run_dir) -> tuple[Path, str, float]:
    out = run_dir / "dataset"
    out_repo = f"{src_repo}_{method}_s{seed}"
    if (out / REPORT_NAME).exists():
        return out, out_repo, 0.0
    cmd = [str(BIN / "lerobot-sbr"), "retrieve", "--repo-id", src_repo, "--root", str(src_root)]
    cmd += ["--expert-episodes", f"0-{n_expert - 1}", "--image-features", cfg.image_features]
    cmd += RETRIEVAL_METHODS[method] + list(cfg.retrieve_args)
    cmd += ["--seed", str(seed), "--device", cfg.device, "--output-root", str(out)]
    cmd += ["--output-repo-id", out_repo, "--force", "--no-progress"]
    return out, out_repo, run_cmd(cmd, run_dir / "retrieve.log")


def train(cfg, ds_repo, ds_root, episodes, seed, run_dir) -> tuple[Path, float]:
    out = run_dir / "train"
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    if ckpt.exists():
        return ckpt, 0.0
    if out.exists():
        import shutil

        shutil.rmtree(out)  # lerobot-train refuses an existing output_dir without --resume
    cmd = [str(BIN / "lerobot-train"), "--policy.type=baku_sbr", f"--dataset.repo_id={ds_repo}"]
    cmd += [f"--dataset.root={ds_root}", "--policy.push_to_hub=false", f"--policy.device={cfg.device}"]
    cmd += ["--num_workers=0", f"--steps={cfg.train_steps}", f"--batch_size={cfg.batch_size}"]
    cmd += [f"--output_dir={out}", f"--seed={seed}", "--wandb.enable=false"]
    cmd += [f"--save_freq={cfg.train_steps}", f"--log_freq={max(1, cfg.train_steps // 10)}"]
    if episodes is not None:
        cmd += ["--dataset.episodes=[" + ",".join(map(str, episodes)) + "]"]
    cmd += list(cfg.policy_args)
    return ckpt, run_cmd(cmd, run_dir / "train.log")


def evaluate(cfg, ckpt, task, run_dir) -> tuple[float, float]:
    out = run_dir / "eval"
    info = out / "eval_info.json"
    if not info.exists():
        if out.exists():
            import shutil

            shutil.rmtree(out)
        cmd = [str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=sbr_metaworld"]
        cmd += [f"--env.task={task}", f"--eval.n_episodes={cfg.eval_episodes}"]
        cmd += [f"--eval.batch_size={cfg.eval_batch_size}", f"--seed={cfg.eval_seed}"]
        cmd += [f"--policy.device={cfg.device}", f"--output_dir={out}"]
        if cfg.image_size == 0:
            cmd += ["--env.cameras=none"]
        else:
            cmd += [f"--env.cameras={','.join(cfg.cameras or ['corner2', 'gripperPOV'])}"]
            cmd += [f"--env.image_size={cfg.image_size}"]
        seconds = run_cmd(cmd, run_dir / "eval.log")
    else:
        seconds = 0.0
    data = json.loads(info.read_text())
    return float(data["overall"]["pc_success"]), seconds


def expert_output_episodes(report: RetrievalReport) -> list[int]:
    """The output episode indices of the expert episodes of a retrieval output, sorted."""
    return sorted(int(e["output_episode"]) for e in report.expert_output_episodes)


def run_dir_of(work: Path, task: str, method: str, seed: int, n_expert: int) -> Path:
    return work / "runs" / f"{task}_e{n_expert}" / method / f"seed{seed}"


def prepared_run(work: Path, task: str, method: str, seed: int, n_expert: int, rerun: bool):
    """The run's folder and its cached result (None when it must run; the folder is then new or emptied)."""
    run_dir = run_dir_of(work, task, method, seed, n_expert)
    result_file = run_dir / "result.json"
    if result_file.exists() and not rerun:
        return run_dir, json.loads(result_file.read_text())
    if rerun and run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir, None


def run_one(cfg, task, method, seed, src_root, src_repo, n_expert, work, rerun) -> dict:
    run_dir, cached = prepared_run(work, task, method, seed, n_expert, rerun)
    if cached is not None:
        return cached
    result_file = run_dir / "result.json"
    labels = json.loads((src_root / LABELS_FILE).read_text())
    result: dict = {"task": task, "method": method, "seed": seed, "n_expert": n_expert}
    n_total = len(labels["episodes"])
    if method == "bc_exp":
        ds_repo, ds_root, episodes = src_repo, src_root, list(range(n_expert))
        result["retrieve_s"] = 0.0
    elif method == "bc_exp_own":
        ds_root, ds_repo = experts_only(src_root, src_repo, n_expert, n_total, work)
        episodes, result["retrieve_s"] = None, 0.0
    elif method == "bc_all":
        ds_repo, ds_root, episodes = src_repo, src_root, None
        result["retrieve_s"] = 0.0
        result["train_episodes"] = n_total
    else:
        ds_root, ds_repo, result["retrieve_s"] = retrieve(
            cfg, method, src_root, src_repo, n_expert, seed, run_dir
        )
        report = RetrievalReport.load(ds_root)
        episodes = expert_output_episodes(report) if method in EXPERT_PART_METHODS else None
        result["retrieval"] = retrieval_quality(ds_root, labels)
        result["retrieval"]["segments"] = len(report.segments)
        result["retrieval"]["output_frames"] = report.output["num_frames"]
    ckpt, result["train_s"] = train(cfg, ds_repo, ds_root, episodes, seed, run_dir)
    result["success"], result["eval_s"] = evaluate(cfg, ckpt, task, run_dir)
    result_file.write_text(json.dumps(result, indent=2))
    print(f"  {task} {method} seed {seed} N_e={n_expert}: success {result['success']:.0f}%", flush=True)
    return result


def run_key(job_args: tuple) -> tuple:
    """(task, method, seed, n_expert) of ``run_one``'s arguments: what names a run and its folder."""
    _, task, method, seed, _, _, n_expert, _, _ = job_args
    return task, method, seed, n_expert


def run_jobs(jobs, n_parallel, cfg, results_dir: Path, command: str, t0: float, notes: list[str]):
    """Runs ``run_one`` for every job, ``n_parallel`` at a time, and rewrites the report after each one.

    Returns the grid and sweep results in the jobs' order (not their completion order). A failed run is
    reported and skipped so that the others still land; the exit status says so.
    """
    # A sweep run with the grid's N_e is the grid's run (same folder): run it once, report it in both.
    first: dict[tuple, int] = {}
    for i, (_, a) in enumerate(jobs):
        first.setdefault(run_key(a), i)
    owner = [first[run_key(a)] for _, a in jobs]

    def ordered(finished: dict[int, dict], kind: str) -> list[dict]:
        return [finished[owner[i]] for i, (k, _) in enumerate(jobs) if k == kind and owner[i] in finished]

    def report(pairs: list[tuple[int, dict]]) -> None:
        finished = dict(pairs)
        grid, sweep = ordered(finished, "grid"), ordered(finished, "sweep")
        write_report(cfg, grid, sweep, results_dir, command, time.time() - t0, notes)

    unique = [(i, *run_key(jobs[i][1])) for i in sorted(set(owner))]
    pairs, failures = run_parallel(unique, lambda i, *_: (i, run_one(*jobs[i][1])), n_parallel, report)
    if failures:
        raise SystemExit(f"{len(failures)} run(s) failed; the report holds the others. First: {failures[0]}")
    finished = dict(pairs)
    return ordered(finished, "grid"), ordered(finished, "sweep")


# ----------------------------------------------------------------------------------------------- reporting
def per_seed_means(results: list[dict], method: str, tasks: list[str]) -> list[float]:
    """Per training seed, the method's success averaged over the tasks (seeds that have every task)."""
    seeds = sorted({r["seed"] for r in results if r["method"] == method})
    out = []
    for s in seeds:
        vals = {r["task"]: r["success"] for r in results if r["method"] == method and r["seed"] == s}
        if all(t in vals for t in tasks):
            out.append(float(np.mean([vals[t] for t in tasks])))
    return out


COMPARED = ("bc_exp", "bc_all", "ilid")


def successes(results: list[dict], task: str, method: str) -> list[float]:
    """The success rates of ``method``'s runs on ``task``, one per seed."""
    return [r["success"] for r in results if r["task"] == task and r["method"] == method]


def success_table(results: list[dict], tasks: list[str], methods: list[str]) -> list[str]:
    header = ["method", *tasks, "mean over tasks", *(f"vs {LABELS[o]}" for o in COMPARED)]
    lines = [markdown_row(header), markdown_rule(len(header))]
    for m in methods:
        cells = [fmt_mean_se(successes(results, t, m)) for t in tasks]
        mine = per_seed_means(results, m, tasks)
        vs = []
        for o in COMPARED:
            theirs = per_seed_means(results, o, tasks)
            vs.append("–" if m == o or not theirs or not mine else compare(mine, theirs))
        row = [LABELS[m], *cells, fmt_mean_se(mine), *vs]
        lines.append(markdown_row(row))
    return lines


def gap_cell(a: list[float], b: list[float]) -> str:
    """``+10.0 ± 3.7 better``: mean(a) - mean(b), the SE of the gap and :func:`compare`'s verdict."""
    if not a or not b:
        return "–"
    gap, se = gap_se(a, b)
    return f"{gap:+.1f} (1 seed)" if se is None else f"{gap:+.1f} ± {se:.1f} {compare(a, b)}"


def per_task_table(
    results: list[dict], tasks: list[str], methods: list[str], base: str = "bc_exp"
) -> list[str]:
    """Per task, each method's gap to ``base`` (the per-task verdicts the mean-over-tasks table hides)."""

    lines = [markdown_row(["method", *tasks]), markdown_rule(len(tasks) + 1)]
    for m in methods:
        if m != base:
            lines.append(
                markdown_row(
                    [
                        LABELS[m],
                        *(gap_cell(successes(results, t, m), successes(results, t, base)) for t in tasks),
                    ]
                )
            )
    return lines


def delta_flag(method: str) -> tuple[str, str] | None:
    """(encoder, δ) of a retrieval method whose flags set only the encoder and δ (δ "default" when unset),
    and with ``--delta auto`` its criterion; None for any other method (ILID-style, action agreement, the
    expert-part control, ...)."""
    flags = RETRIEVAL_METHODS.get(method)
    if (
        flags is None
        or method in EXPERT_PART_METHODS
        or len(flags) % 2
        or not set(flags[::2]) <= {"--encoder", "--delta", "--delta-criterion"}
    ):
        return None
    values = dict(zip(flags[::2], flags[1::2], strict=True))
    if "--delta-criterion" in values and values.get("--delta") != "auto":
        return None
    default_encoder = RetrieveConfig().encoder.type
    return values.get("--encoder", default_encoder), values.get("--delta", "default")


def delta_table(results: list[dict], tasks: list[str], methods: list[str]) -> list[str]:
    """Per task, each ``--delta auto`` method against the best fixed δ of the same encoder (the fixed δ
    with the highest mean success there), with the SE of the gap and :func:`compare`'s verdict."""
    kinds = {m: delta_flag(m) for m in methods}
    auto = [m for m, k in kinds.items() if k and k[1] == "auto"]
    lines = []
    for a in auto:
        fixed = [m for m, k in kinds.items() if k and k[0] == kinds[a][0] and k[1] != "auto"]
        for t in tasks:
            ran = [m for m in fixed if successes(results, t, m)]
            if not ran or not successes(results, t, a):
                continue
            best = max(ran, key=lambda m: np.mean(successes(results, t, m)))
            mine, top = successes(results, t, a), successes(results, t, best)
            deltas = sorted({r["retrieval"]["delta"] for r in results if r["task"] == t and r["method"] == a})
            chose = ", ".join(f"{d:g}" for d in deltas)
            row = [LABELS[a], t, f"{LABELS[best]}: {fmt_mean_se(top)}", fmt_mean_se(mine), chose]
            lines.append(markdown_row([*row, gap_cell(mine, top)]))
    if not lines:
        return []
    header = ["auto method", "task", "best fixed δ (mean ± SE)", "auto", "δ auto chose", "gap to best"]
    return [markdown_row(header), markdown_rule(len(header)), *lines]


def defined_precisions(retrievals: list[dict]) -> list[float]:
    """The runs' precisions, leaving out runs that retrieved nothing (precision NaN)."""
    return [x["precision"] for x in retrievals if not math.isnan(x["precision"])]


def retrieval_table(results: list[dict], tasks: list[str], methods: list[str]) -> list[str]:
    lines = [
        "| task | method | retrieved frames | output frames | precision | recall "
        "| retrieved per kind (first seed) |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in tasks:
        for m in methods:
            rs = [r for r in results if r["task"] == t and r["method"] == m and "retrieval" in r]
            if not rs:
                continue
            q = [r["retrieval"] for r in rs]
            prec = defined_precisions(q)
            lines.append(
                f"| {t} | {LABELS[m]} | {fmt_mean_se([x['retrieved_frames'] for x in q], 0)} | "
                f"{fmt_mean_se([x['output_frames'] for x in q], 0)} | "
                f"{fmt_mean_se(prec, 2) if prec else 'n/a (nothing retrieved)'} | "
                f"{fmt_mean_se([x['recall'] for x in q], 3)} | {q[0]['retrieved_per_kind']} |"
            )
    return lines


def timing_table(results: list[dict]) -> list[str]:
    lines = [
        "| method | runs | retrieve s (mean) | train s (mean) | eval s (mean) |",
        "|---|---|---|---|---|",
    ]
    for m in (*SOURCE_METHODS, *RETRIEVAL_METHODS):
        rs = [r for r in results if r["method"] == m and r.get("train_s", 0) > 0]
        if rs:
            lines.append(
                f"| {LABELS[m]} | {len(rs)} | {np.mean([r['retrieve_s'] for r in rs]):.0f} | "
                f"{np.mean([r['train_s'] for r in rs]):.0f} | {np.mean([r['eval_s'] for r in rs]):.0f} |"
            )
    return lines


def method_colors(n: int) -> list[tuple[float, ...]]:
    """One bar colour per method: matplotlib's default cycle repeats after 10, so more take tab20 (and
    repeat only past 20)."""
    from matplotlib import colormaps

    palette = colormaps["tab10" if n <= 10 else "tab20"].colors
    return [palette[i % len(palette)] for i in range(n)]


def plot(results: list[dict], tasks: list[str], methods: list[str], path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no plot (pip install matplotlib)")
        return False
    # Bars narrow instead of the figure widening past 16 in; the legend goes below, in columns.
    fig, ax = plt.subplots(figsize=(min(16.0, 2.2 + 1.6 * len(tasks) * max(1, len(methods)) / 3), 4.2))
    width = 0.8 / max(1, len(methods))
    colors = method_colors(len(methods))
    for j, m in enumerate(methods):
        means, ses = [], []
        for t in tasks:
            mu, se = mean_se([r["success"] for r in results if r["task"] == t and r["method"] == m])
            means.append(mu)
            ses.append(se or 0.0)
        x = np.arange(len(tasks)) + (j - (len(methods) - 1) / 2) * width
        ax.bar(x, means, width, yerr=ses, capsize=3, label=LABELS[m], color=colors[j])
        for t_i, t in enumerate(tasks):
            pts = [r["success"] for r in results if r["task"] == t and r["method"] == m]
            ax.scatter([x[t_i]] * len(pts), pts, color="k", s=8, zorder=3)
    ax.set_xticks(np.arange(len(tasks)), tasks)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=min(4, max(1, len(methods))))
    ax.set_title("baku_sbr success (mean ± SE over seeds; dots: seeds)", fontsize=9)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return True


def versions() -> dict:
    """Python, the platform, the packages of :data:`VERSION_PACKAGES` and the git commit, for the report."""
    found = package_versions(VERSION_PACKAGES)
    out = {"python": found.pop("python"), "platform": platform.platform(), **found}
    try:
        out["git_commit"] = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        pass
    return out


def sweep_table(cfg: BenchConfig, sweep: list[dict]) -> list[str]:
    """The N_e sweep section: success per method and N_e, then what each retrieval method retrieved."""
    sweep_methods = [m for m in cfg.sweep_methods if any(r["method"] == m for r in sweep)]
    lines = ["## N_e sweep (" + str(cfg.sweep_task) + ")", ""]
    lines += [markdown_row(["method", *(f"N_e={n}" for n in cfg.sweep_n_expert)])]
    lines += [markdown_rule(len(cfg.sweep_n_expert) + 1)]
    for m in sweep_methods:
        cells = [
            fmt_mean_se([r["success"] for r in sweep if r["method"] == m and r["n_expert"] == n])
            for n in cfg.sweep_n_expert
        ]
        lines.append(markdown_row([LABELS[m], *cells]))
    for m in sweep_methods:
        if not any("retrieval" in r for r in sweep if r["method"] == m):
            continue
        cells = []
        for n in cfg.sweep_n_expert:
            runs = [r for r in sweep if r["method"] == m and r["n_expert"] == n]
            q = [r["retrieval"] for r in runs if "retrieval" in r]
            prec = defined_precisions(q)
            cells.append(
                f"{fmt_mean_se([x['retrieved_frames'] for x in q], 0)} frames, precision "
                f"{fmt_mean_se(prec, 2) if prec else 'n/a'}"
            )
        lines.append(markdown_row([f"{LABELS[m]}: retrieved", *cells]))
    lines.append("")
    return lines


def report_head(cfg: BenchConfig, results: list[dict], tasks: list[str], command: str) -> list[str]:
    """Title, command and config line of the report."""
    seeds_run = sorted({r["seed"] for r in results})
    return [
        f"# Policy benchmark: {cfg.name}",
        "",
        f"Command: `{command}`",
        "",
        f"Config: tasks {tasks}, training seeds {seeds_run}, {cfg.n_expert} expert + "
        f"{cfg.n_imperfect} imperfect episodes (data seed {cfg.data_seed}), "
        f"image size {cfg.image_size} (0 = state only), "
        f"{cfg.train_steps} training steps at batch {cfg.batch_size}, policy flags {cfg.policy_args}, "
        f"retrieve flags {cfg.retrieve_args} (defaults otherwise), {cfg.eval_episodes} eval episodes "
        f"(lerobot-eval seed {cfg.eval_seed}, identical initial states for every method).",
        "",
    ]


def restored_lines(results: list[dict]) -> list[str]:
    """Which runs came from ``--restore-from`` files (measured when and where those were written)."""
    sources: dict[str, int] = {}
    for r in results:
        if "restored_from" in r:
            sources[r["restored_from"]] = sources.get(r["restored_from"], 0) + 1
    if not sources:
        return []
    parts = [f"{n} from `{path}`" for path, n in sources.items()]
    return [
        f"Restored runs ({', '.join(parts)}): measured when those files were written (their versions block "
        "gives the commit and machine); the other runs were measured by this grid's own invocations.",
        "",
    ]


def write_report(
    cfg, results, sweep, results_dir: Path, command: str, wall: float, notes: list[str], echo: bool = False
) -> None:
    """Writes ``policy_benchmark_<name>.md`` / ``.json`` (and the plot) into ``results_dir``."""
    results_dir.mkdir(parents=True, exist_ok=True)
    tasks = [t for t in cfg.tasks if any(r["task"] == t for r in results)]
    methods = [m for m in cfg.methods if any(r["method"] == m for r in results)]
    stem = f"policy_benchmark_{cfg.name}"
    png = results_dir / f"{stem}.png"
    has_plot = plot(results, tasks, methods, png) if results else False
    v = versions()
    lines = [
        *report_head(cfg, results, tasks, command),
        "## Success rate (%), mean ± standard error over training seeds",
        "",
        "A gap under two standard errors of the difference (sqrt(SE_a² + SE_b²), over per-seed means across "
        "tasks) is reported as *no difference*.",
        "",
        *success_table(results, tasks, methods),
        "",
        "## Per task: gap to BC-exp (points, ± SE of the gap, verdict)",
        "",
        *per_task_table(results, tasks, methods),
        "",
        "## Retrieval against the generator's labels",
        "",
        "Useful imperfect frames: every frame of a `noisy_*` episode, and the frames of a `recovery` or "
        "`detour` episode from its hand-over to the expert on. Precision = useful retrieved / retrieved; "
        "recall = useful retrieved / useful imperfect frames. Output frames include the expert episodes and "
        "the context padding.",
        "",
        *retrieval_table(results, tasks, methods),
        "",
    ]
    if deltas := delta_table(results, tasks, methods):
        lines += ["## `--delta auto` against the best fixed δ, per task", "", *deltas, ""]
    if sweep:
        lines += sweep_table(cfg, sweep)
    lines += ["## Time per run (seconds, wall, this machine)", "", *timing_table(results + sweep), ""]
    lines += [f"Total wall time of this invocation: {wall:.0f} s.", ""]
    lines += restored_lines(results + sweep)
    if notes:
        lines += ["## Notes", "", *notes, ""]
    if has_plot:
        lines += [f"![success]({png.name})", ""]
    lines += ["## Versions", "", "```", json.dumps(v, indent=2), "```", ""]
    (results_dir / f"{stem}.md").write_text("\n".join(lines))
    raw = {"config": cfg.__dict__, "command": command, "versions": v, "results": results, "sweep": sweep}
    (results_dir / f"{stem}.json").write_text(json.dumps(raw, indent=2, default=str))
    if echo:
        print("\n".join(lines))


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's flags (BenchConfig overrides, the report-only and diagnose modes)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="JSON config (configs/benchmark/*.json); keys are BenchConfig fields.")
    p.add_argument("--tasks", nargs="+")
    p.add_argument("--seeds", nargs="+", type=int)
    p.add_argument("--methods", nargs="+", help=f"Subset of {list(ALL_METHODS)} and method_variants.")
    p.add_argument("--train-steps", type=int)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--no-sweep", action="store_true", help="Skip the N_e sweep.")
    p.add_argument(
        "--jobs",
        type=int,
        help="Runs side by side (each retrieve/train/eval subprocess gets OMP_NUM_THREADS=1 unless set).",
    )
    p.add_argument("--work-dir")
    p.add_argument("--results-dir", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--rerun", action="store_true", help="Repeat runs whose result.json exists.")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="Run nothing: write the report from the grid's finished runs (those with a result.json).",
    )
    p.add_argument("--note", action="append", default=[], help="Line added to the report's notes.")
    p.add_argument(
        "--restore-from",
        action="append",
        default=[],
        metavar="JSON",
        help="A results JSON of this config (benchmarks/results/policy_benchmark_<name>.json): its runs "
        "become the work folder's cached result.json where none exists, so a new checkout re-reports the "
        "committed runs beside new ones without repeating them.",
    )
    p.add_argument(
        "--diagnose",
        metavar="RUN_DIR",
        help="Only re-score a retrieve run (its folder holding dataset/sbr_frames.npz) for --deltas and both "
        "search modes against the labels of --labels; prints a table and writes it beside the results.",
    )
    p.add_argument("--labels", help="With --diagnose: the source dataset's meta/metaworld_labels.json.")
    p.add_argument("--deltas", nargs="+", type=float, default=[0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99])
    p.add_argument("--k", type=int, default=10, help="With --diagnose: K.")
    return p


def diagnose(args: argparse.Namespace) -> int:
    """``--diagnose``: re-scores a retrieve run's saved latents for ``--deltas``; prints, writes the table."""
    labels = json.loads(Path(args.labels).read_text())
    rows = delta_sweep(Path(args.diagnose) / "dataset", labels, args.deltas, args.k)
    lines = [
        f"Re-scored search on the saved latents of {args.diagnose} (K={args.k}).",
        "",
        "| mode | δ | radius | retrieved frames | precision | recall | retrieved per kind |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['delta']} | {r['radius']:.3f} | {r['retrieved_frames']} | "
            f"{r['precision']:.2f} | {r['recall']:.3f} | {r['retrieved_per_kind']} |"
        )
    print("\n".join(lines))
    Path(args.results_dir).mkdir(parents=True, exist_ok=True)
    stem = Path(args.results_dir) / f"delta_sweep_{Path(args.diagnose).parent.name}"
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    stem.with_suffix(".json").write_text(json.dumps(rows, indent=2))
    return 0


def config_from_args(args: argparse.Namespace) -> BenchConfig:
    """``--config`` with the flags that override it."""
    cfg = BenchConfig.load(args.config)
    for key in ("tasks", "seeds", "methods", "train_steps", "eval_episodes", "work_dir", "jobs"):
        if getattr(args, key) is not None:
            setattr(cfg, key, getattr(args, key))
    if args.no_sweep:
        cfg.run_sweep = False
    unknown = [m for m in cfg.methods if m not in (*SOURCE_METHODS, *RETRIEVAL_METHODS)]
    if unknown:
        raise SystemExit(f"Unknown methods {unknown}; choose from {[*SOURCE_METHODS, *RETRIEVAL_METHODS]}.")
    return cfg


def sweep_sources(
    cfg: BenchConfig, data: dict[str, Path], work: Path, report_only: bool
) -> list[tuple[int, Path, str]]:
    """(N_e, dataset root, repo id) of every N_e of the sweep: the task's dataset with fewer experts."""
    if not (cfg.run_sweep and cfg.sweep_task):
        return []
    task = cfg.sweep_task
    src_root = data.get(task) or make_data(cfg, task, work, generate=not report_only)[0]
    sources = []
    for n in cfg.sweep_n_expert:
        if n == cfg.n_expert or report_only:
            sources.append((n, src_root, repo_id(task, cfg.n_expert)))
        else:
            sources.append((n, *subset_experts(src_root, repo_id(task, cfg.n_expert), cfg.n_expert, n, work)))
    return sources


# BenchConfig fields that decide what a run measures: a results JSON is restored only where they agree.
RUN_DEFINING_KEYS = (
    "n_expert", "n_imperfect", "data_seed", "mix", "image_size", "cameras", "image_features",
    "retrieve_args", "train_steps", "batch_size", "policy_args", "eval_episodes", "eval_seed", "device",
)  # fmt: skip


def restore_runs(cfg: BenchConfig, jobs: list[tuple[str, tuple]], work: Path, path: Path) -> int:
    """Writes the runs of results JSON ``path`` that ``jobs`` holds as their cached ``result.json`` (marked
    ``restored_from``), where the work folder has none. Returns how many it wrote.

    Raises:
        SystemExit: The JSON's config differs from ``cfg`` in a key that changes what a run measures, or in
            the retrieve flags of a method it would restore.
    """
    saved = json.loads(path.read_text())
    old = saved["config"]
    defaults = BenchConfig()
    differ = [k for k in RUN_DEFINING_KEYS if old.get(k, getattr(defaults, k)) != getattr(cfg, k)]
    if differ:
        raise SystemExit(
            f"--restore-from {path}: its config differs in {differ}; these runs measure another grid."
        )
    wanted = {run_key(a) for _, a in jobs}
    written = 0
    for result in saved["results"] + (saved.get("sweep") or []):
        key = (result["task"], result["method"], result["seed"], result["n_expert"])
        result_file = run_dir_of(work, *key) / "result.json"
        if key not in wanted or result_file.exists():
            continue
        flags = old.get("method_variants", {}).get(key[1])
        if flags is not None and flags != RETRIEVAL_METHODS.get(key[1]):
            raise SystemExit(f"--restore-from {path}: method {key[1]!r} had other retrieve flags ({flags}).")
        result_file.parent.mkdir(parents=True, exist_ok=True)
        result_file.write_text(json.dumps({**result, "restored_from": str(path)}, indent=2))
        written += 1
    return written


def job_list(
    cfg: BenchConfig, data: dict[str, Path], sweep: list[tuple[int, Path, str]], work: Path, rerun: bool
) -> list[tuple[str, tuple]]:
    """``("grid" | "sweep", run_one arguments)`` of every run, seed-major over the grid and the sweep.

    Seed-major: a time box that cuts the run leaves complete seeds.
    """
    jobs: list[tuple[str, tuple]] = []
    for seed in cfg.seeds:
        for task in cfg.tasks:
            for method in cfg.methods:
                if seed not in cfg.seeds_of(method):
                    continue
                src = (data[task], repo_id(task, cfg.n_expert), cfg.n_expert)
                jobs.append(("grid", (cfg, task, method, seed, *src, work, rerun)))
        for n, root, rid in sweep:
            for method in cfg.sweep_methods:
                jobs.append(("sweep", (cfg, cfg.sweep_task, method, seed, root, rid, n, work, rerun)))
    return jobs


def main(argv: list[str] | None = None) -> int:
    """Runs the grid and the sweep (or only re-reports, or diagnoses one run); writes the report."""
    args = build_parser().parse_args(argv)
    if args.diagnose:
        return diagnose(args)
    cfg = config_from_args(args)
    work = Path(cfg.work_dir)
    if not work.is_absolute():
        work = REPO / work
    command = shlex.join([sys.executable, *(sys.argv if argv is None else ["policy_benchmark.py", *argv])])
    t0 = time.time()
    data = {}
    for task in cfg.tasks:
        data[task] = make_data(cfg, task, work, generate=not args.report_only)[0]
    jobs = job_list(cfg, data, sweep_sources(cfg, data, work, args.report_only), work, args.rerun)
    for path in args.restore_from:
        print(
            f"--restore-from {path}: {restore_runs(cfg, jobs, work, Path(path))} run(s) restored", flush=True
        )
    jobs = drop_removed(cfg, jobs, work)
    if args.report_only:
        jobs = [(k, a) for k, a in jobs if (run_dir_of(work, *run_key(a)) / "result.json").exists()]
        print(f"--report-only: {len(jobs)} finished runs in {work}", flush=True)
    results, sweep = run_jobs(jobs, cfg.jobs, cfg, Path(args.results_dir), command, t0, args.note)
    write_report(cfg, results, sweep, Path(args.results_dir), command, time.time() - t0, args.note, echo=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
