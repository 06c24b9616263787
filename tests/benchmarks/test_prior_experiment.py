"""Fast checks of the prior-data experiment's pure functions (no training, no simulator)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks import policy_benchmark as pb
from benchmarks import prior_experiment as pe
from benchmarks.common import run_parallel

_CONFIG = Path(pe.__file__).resolve().parent.parent / "configs" / "benchmark" / "prior.json"


@pytest.fixture(autouse=True)
def _restore_method_tables():
    """The experiment registers methods in policy_benchmark's tables; undo it after each test."""
    methods, labels = dict(pb.RETRIEVAL_METHODS), dict(pb.LABELS)
    yield
    pb.RETRIEVAL_METHODS.clear()
    pb.RETRIEVAL_METHODS.update(methods)
    pb.LABELS.clear()
    pb.LABELS.update(labels)


def _labels(task, kinds, handover=None):
    episodes = [{"episode_index": i, "kind": k} for i, k in enumerate(kinds)]
    for i, frame in (handover or {}).items():
        episodes[i]["handover_frame"] = frame
    return {"config": {"task": task}, "episodes": episodes}


def _sources():
    return [
        {"index": 0, "name": "main", "role": "main", "repo_id": "r/main", "root": "/m"},
        {"index": 1, "name": "p1", "role": "prior", "repo_id": "r/p1", "root": "/p1"},
        {"index": 2, "name": "p2", "role": "prior", "repo_id": "r/p2", "root": "/p2"},
    ]


def _arrays():
    # rows: main ep0 (expert) f0-1, main ep1 (noisy) f0-2, main ep2 (random) f0-1,
    #       p1 ep0 (expert) f0-1, p1 ep1 (recovery, handover 1) f0-2, p2 ep0 (wrong_goal) f0-1
    source = np.array([0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 2], dtype=np.int8)
    episode = np.array([0, 0, 1, 1, 1, 2, 2, 0, 0, 1, 1, 1, 0, 0])
    frame = np.array([0, 1, 0, 1, 2, 0, 1, 0, 1, 0, 1, 2, 0, 1])
    imperfect_rows = np.arange(2, 14)  # every row but the main dataset's expert episode
    # retrieved: main ep1 f0 f1, main ep2 f0; p1 ep0 f0, p1 ep1 f0 f2; nothing of p2
    step = np.array([0, 1, -1, 2, -1, 0, -1, 0, -1, 1, -1, -1])
    return {
        "source": source,
        "episode_index": episode,
        "frame_index": frame,
        "imperfect_rows": imperfect_rows,
        "step": step,
    }


def _all_labels():
    return {
        0: _labels("pick-place-v3", ["expert", "noisy_0.3", "random"]),
        1: _labels("push-v3", ["expert", "recovery"], handover={1: 1}),
        2: _labels("reach-v3", ["wrong_goal"]),
    }


def test_useful_mask_counts_expert_episodes_and_keeps_the_benchmark_rule():
    labels = _labels("push-v3", ["expert", "noisy_0.6", "recovery", "random"], handover={2: 1})
    ep = np.array([0, 1, 2, 2, 3])
    fr = np.array([0, 0, 0, 1, 0])
    assert pe.useful_mask(labels, ep, fr).tolist() == [True, True, False, True, False]
    assert pb.useful_frame_mask(labels, ep, fr).tolist() == [False, True, False, True, False]


def test_source_accounting_per_source():
    out = pe.source_accounting(_arrays(), _sources(), _all_labels())
    by = {s["name"]: s for s in out}
    assert [s["task"] for s in out] == ["pick-place-v3", "push-v3", "reach-v3"]
    main, p1, p2 = by["main"], by["p1"], by["p2"]
    assert (main["imperfect_frames"], main["retrieved_frames"], main["useful_retrieved"]) == (5, 3, 2)
    assert main["precision"] == pytest.approx(2 / 3) and main["recall"] == pytest.approx(2 / 3)
    assert main["retrieved_per_kind"] == {"noisy_0.3": 2, "random": 1}
    # p1: expert f0 (useful) + recovery f0 (before the hand-over) + recovery f2 (after): 2 of 3 useful
    assert (p1["imperfect_frames"], p1["retrieved_frames"], p1["useful_retrieved"]) == (5, 3, 2)
    assert p1["useful_frames"] == 4 and p1["recall"] == pytest.approx(0.5)
    assert p1["retrieved_per_kind"] == {"expert": 1, "recovery": 2}
    assert p2["retrieved_frames"] == 0 and math.isnan(p2["precision"])
    assert p2["useful_frames"] == 0 and math.isnan(p2["recall"])  # wrong_goal: nothing useful to recall
    assert sum(s["share"] for s in out) == pytest.approx(1.0)
    assert main["share"] == pytest.approx(0.5) and p2["role"] == "prior" and p2["repo_id"] == "r/p2"


def test_source_accounting_without_labels_and_without_retrieval():
    labels = _all_labels() | {2: None}
    out = pe.source_accounting(_arrays(), _sources(), labels)
    assert out[2]["task"] == "p2" and out[2]["useful_retrieved"] is None and math.isnan(out[2]["precision"])
    nothing = _arrays() | {"step": -np.ones(12, dtype=int)}
    out = pe.source_accounting(nothing, _sources(), _all_labels())
    assert all(s["retrieved_frames"] == 0 and math.isnan(s["share"]) for s in out)


def test_labels_of_reads_each_root_and_tolerates_missing_labels(tmp_path):
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "metaworld_labels.json").write_text(json.dumps(_labels("push-v3", ["expert"])))
    sources = [{"index": 0, "root": str(root)}, {"index": 1, "root": str(tmp_path / "none")}, {"index": 2}]
    labels = pe.labels_of(sources)
    assert labels[0]["config"]["task"] == "push-v3" and labels[1] is None and labels[2] is None


def _info(root: Path, features: dict) -> Path:
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"features": features}))
    return root


def test_feature_mismatches(tmp_path):
    feats = {"observation.state": {"dtype": "float32", "shape": [4], "names": ["x", "y", "z", "g"]}}
    target = _info(tmp_path / "t", feats)
    same = _info(tmp_path / "same", feats)
    other = _info(
        tmp_path / "other", {"observation.state": {"dtype": "float32", "shape": [7], "names": None}}
    )
    assert pe.feature_mismatches(target, [same]) == []
    bad = pe.feature_mismatches(target, [same, other])
    assert len(bad) == 1 and bad[0].startswith("other: 'observation.state'")


def test_config_loads_with_five_distinct_prior_tasks():
    cfg, prior = pe.load_config(_CONFIG)
    assert cfg.tasks == ["pick-place-v3"] and cfg.n_expert == 5 and cfg.n_imperfect == 100
    assert cfg.seeds == [0, 1, 2] and cfg.methods == ["bc_exp", "sbr_world_model", "sbr_prior"]
    assert (cfg.train_steps, cfg.batch_size, cfg.eval_episodes, cfg.jobs, cfg.image_size) == (
        1000,
        32,
        20,
        2,
        0,
    )
    ne5 = pb.BenchConfig.load(str(_CONFIG.parent / "state_ne5_auto.json"))
    assert cfg.policy_args == ne5.policy_args and cfg.work_dir.startswith("outputs/")
    assert len(prior.tasks) == 5 and len(set(prior.tasks)) == 5 and "pick-place-v3" not in prior.tasks
    assert all(t.endswith("-v3") for t in prior.tasks) and prior.n_expert + prior.n_imperfect == 50
    assert prior.data_seed != cfg.data_seed  # else reach-v3 / push-v3 repeat the target's initial states


def test_config_rejects_unknown_keys_and_repeated_prior_tasks(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tasks": ["pick-place-v3"], "prior": {"tasks": ["push-v3"], "oops": 1}}))
    with pytest.raises(SystemExit, match="oops"):
        pe.load_config(bad)
    bad.write_text(json.dumps({"tasks": ["pick-place-v3"], "prior": {"tasks": ["push-v3", "push-v3"]}}))
    with pytest.raises(SystemExit, match="distinct"):
        pe.load_config(bad)
    bad.write_text(json.dumps({"tasks": ["pick-place-v3", "push-v3"]}))
    with pytest.raises(SystemExit, match="one target task"):
        pe.load_config(bad)


def test_prior_method_flags_and_paths(tmp_path):
    cfg, prior = pe.load_config(_CONFIG)
    datasets = pe.datasets_of(cfg, prior, tmp_path)
    assert [d.role for d in datasets] == ["target"] + ["prior"] * 5
    assert datasets[0].root == tmp_path / "data" / "pick-place-v3_e5_i100_s0"
    assert datasets[1].root.name == f"{prior.tasks[0]}_e10_i40_s1"
    assert datasets[1].repo_id == f"lerobot_sbr/bench_{prior.tasks[0]}_e10"
    pe.register_prior_method(datasets[1:])
    flags = pb.RETRIEVAL_METHODS["sbr_prior"]
    assert flags[:2] == ["--encoder", "world_model"]
    i, j = flags.index("--prior-repo-id"), flags.index("--prior-root")
    assert flags[i + 1 : j] == [d.repo_id for d in datasets[1:]]
    assert flags[j + 1 : -2] == [str(d.root) for d in datasets[1:]]
    assert flags[-2:] == ["--prior-tasks", "all"]  # other tasks: the default --prior-tasks same drops them
    pe.check_methods(["bc_exp", "sbr_world_model", "sbr_prior"])
    with pytest.raises(SystemExit, match="Unknown methods"):
        pe.check_methods(["nope"])


def test_a_same_task_prior_uses_the_default_prior_tasks_and_its_own_method(tmp_path):
    same = tmp_path / "same.json"
    values = {"tasks": ["pick-place-v3"], "methods": ["bc_exp", "sbr", "sbr_prior_same"]}
    same.write_text(json.dumps(values | {"prior": {"tasks": ["pick-place-v3"], "method": "sbr_prior_same"}}))
    cfg, prior = pe.load_config(same)
    datasets = pe.datasets_of(cfg, prior, tmp_path)
    assert datasets[1].root != datasets[0].root and datasets[1].repo_id != datasets[0].repo_id
    pe.register_prior_method(datasets[1:], prior.method, cfg.tasks[0])
    assert "--prior-tasks" not in pb.RETRIEVAL_METHODS["sbr_prior_same"]  # the default, same, keeps them
    assert pe.comparisons(prior.method)[0] == ("sbr_prior_same", "sbr_world_model")
    assert (
        pe.sweep_run_dir(tmp_path, datasets[0], 5, 0.9, prior.method).parent.name
        == "sbr_prior_same_sweep_d0.9"
    )


def test_method_aliases():
    assert pe.canonical_methods(["sbr", "bc_exp", "sbr_world_model", "sbr_prior"]) == [
        "sbr_world_model",
        "bc_exp",
        "sbr_prior",
    ]


def _results():
    out = []
    for m, vals in (("bc_exp", [10, 20, 30]), ("sbr_world_model", [15, 25, 35]), ("sbr_prior", [60, 70, 80])):
        for s, v in enumerate(vals):
            r = {"task": "pick-place-v3", "method": m, "seed": s, "n_expert": 5, "success": float(v)}
            out.append(r | {"retrieve_s": 1, "train_s": 2, "eval_s": 3})
    return out


def test_success_and_comparison_tables():
    pb.LABELS["sbr_prior"] = "SBR + prior (5 tasks)"
    results = _results()
    table = "\n".join(pe.success_table(results, ["bc_exp", "sbr_world_model", "sbr_prior"]))
    assert "| BC-exp | 10 | 20 | 30 | 20.0 ± 5.8 | 3 |" in table
    assert "| SBR + prior (5 tasks) | 60 | 70 | 80 | 70.0 ± 5.8 | 3 |" in table
    comp = "\n".join(pe.comparison_table(results))
    # SE of each 5.77, of the gap 8.16: +50 is better, +5 is no difference
    assert "| SBR + prior (5 tasks) vs SBR (world model) | +45.0 | 8.2 | better |" in comp
    assert "| SBR + prior (5 tasks) vs BC-exp | +50.0 | 8.2 | better |" in comp
    assert "| SBR (world model) vs BC-exp | +5.0 | 8.2 | no difference |" in comp
    one = [r for r in results if r["method"] != "sbr_prior"]
    assert "SBR + prior" not in "\n".join(pe.comparison_table(one))


def test_source_tables_render():
    pb.LABELS["sbr_prior"] = "SBR + prior (5 tasks)"
    by_source = pe.source_accounting(_arrays(), _sources(), _all_labels())
    results = [r | {"by_source": by_source} for r in _results() if r["method"] == "sbr_prior"]
    summary = "\n".join(pe.source_summary_table(results, ["sbr_prior"]))
    assert "| SBR + prior (5 tasks) | 1 p1 (prior) | push-v3 | 3 ± 0 | 0.50 ± 0.00 | 0.67 ± 0.00 |" in summary
    assert "| 2 p2 (prior) | reach-v3 | 0 ± 0 | 0.00 ± 0.00 | n/a | n/a |" in summary
    detail = pe.source_detail_table(results, ["sbr_prior"])
    assert len(detail) == 2 + 3 * 3
    assert "| 0 | 1 p1 | push-v3 | 5 | 3 | 0.50 | 2 | 0.67 | 0.500 | {'expert': 1, 'recovery': 2} |" in (
        "\n".join(detail)
    )


def test_sweep_table_lists_what_each_source_gave_per_delta():
    by_source = pe.source_accounting(_arrays(), _sources(), _all_labels())
    rows = [
        {"delta": 0.9, "chosen": 0.9, "by_source": by_source},
        {"delta": "auto", "chosen": 0.95, "by_source": by_source},
    ]
    table = "\n".join(pe.sweep_table(rows))
    assert "| 0.9 | 1 p1 | push-v3 | 3 | 0.50 | 0.67 |" in table
    assert "| auto (chose 0.95) | 0 main | pick-place-v3 | 3 |" in table
    assert "| 0.9 | p2 | – | 0 |" in table  # a prior that gave nothing: one line naming it


def test_run_parallel_keeps_job_order_and_records_failures():
    jobs = [("bc_exp", 0), ("sbr_prior", 0), ("bc_exp", 1)]
    seen = []

    def run(method, seed):
        if method == "sbr_prior":
            raise RuntimeError("command failed: unknown flag --prior-repo-id")
        return {"method": method, "seed": seed}

    results, failures = run_parallel(jobs, run, 2, seen.append)
    assert results == [{"method": "bc_exp", "seed": 0}, {"method": "bc_exp", "seed": 1}]
    assert len(failures) == 1 and "--prior-repo-id" in failures[0] and len(seen) == 2
    assert pe.job_list(pb.BenchConfig(seeds=[0, 1], methods=["a", "b"])) == [
        ("a", 0),
        ("b", 0),
        ("a", 1),
        ("b", 1),
    ]


def test_report_only_reads_finished_runs_and_runs_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(pb, "run_cmd", lambda *a, **k: pytest.fail("--report-only ran a command"))
    monkeypatch.setattr(pe, "versions", lambda: {"python": "x"})
    work, out = tmp_path / "work", tmp_path / "results"
    for r in _results():
        if r["seed"] == 2 or r["method"] == "sbr_world_model":
            continue  # unfinished runs
        run = pb.run_dir_of(work, r["task"], r["method"], r["seed"], r["n_expert"])
        run.mkdir(parents=True)
        (run / "result.json").write_text(json.dumps(r))
    argv = ["--work-dir", str(work), "--results-dir", str(out), "--report-only", "--seeds", "0", "1", "2"]
    assert pe.main(argv) == 0
    report = (out / "prior_experiment.md").read_text()
    assert "| BC-exp | 10 | 20 | 15.0 ± 5.0 | 2 |" in report
    assert "| SBR + prior (5 tasks) | 60 | 70 | 65.0 ± 5.0 | 2 |" in report
    assert "| SBR (world model) |" not in report.split("## Success")[1].split("## Retrieval")[0]
    assert "| target | pick-place-v3 | lerobot_sbr/bench_pick-place-v3_e5 | not generated |" in report
    raw = json.loads((out / "prior_experiment.json").read_text())
    assert len(raw["results"]) == 4 and len(raw["prior"]["tasks"]) == 5
    assert "--prior-repo-id" in raw["config"]["method_variants"]["sbr_prior"]
