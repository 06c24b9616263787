"""Fast checks of the policy benchmark's pure functions (no training, no simulator)."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks import policy_benchmark as pb

_PATH = Path(pb.__file__).resolve()
_CONFIG_DIR = _PATH.parent.parent / "configs" / "benchmark"


def test_mean_se():
    m, s = pb.mean_se([10.0, 20.0, 30.0])
    assert m == pytest.approx(20.0)
    assert s == pytest.approx(10.0 / math.sqrt(3))
    assert pb.mean_se([5.0]) == (5.0, None)
    assert pb.fmt_mean_se([10.0, 20.0, 30.0]) == "20.0 ± 5.8"
    assert pb.fmt_mean_se([5.0]) == "5.0"
    assert pb.fmt_mean_se([]) == "–"


def test_gap_under_two_standard_errors_is_no_difference():
    # se of each = 10/sqrt(3) ~ 5.77; se of the difference ~ 8.16; 2 se ~ 16.3
    a = [10.0, 20.0, 30.0]
    assert pb.compare([x + 15 for x in a], a) == "no difference"
    assert pb.compare([x + 17 for x in a], a) == "better"
    assert pb.compare(a, [x + 17 for x in a]) == "worse"
    assert pb.compare([1.0], a) == "n/a (1 seed)"
    assert pb.compare([5.0, 5.0], [5.0, 5.0]) == "no difference"
    assert pb.compare([6.0, 6.0], [5.0, 5.0]) == "better"


def _labels():
    return {
        "episodes": [
            {"episode_index": 0, "kind": "expert"},
            {"episode_index": 1, "kind": "noisy_0.3"},
            {"episode_index": 2, "kind": "recovery", "handover_frame": 2},
            {"episode_index": 3, "kind": "random"},
            {"episode_index": 4, "kind": "wrong_goal"},
        ]
    }


def test_useful_mask_and_precision_recall():
    # imperfect frames: ep1 x3, ep2 x4 (handover at 2), ep3 x2, ep4 x2
    ep = np.array([1, 1, 1, 2, 2, 2, 2, 3, 3, 4, 4])
    fr = np.array([0, 1, 2, 0, 1, 2, 3, 0, 1, 0, 1])
    useful = pb.useful_frame_mask(_labels(), ep, fr)
    assert useful.tolist() == [True, True, True, False, False, True, True, False, False, False, False]
    retrieved = np.array([1, 1, 0, 1, 0, 1, 0, 1, 0, 0, 0], dtype=bool)
    q = pb.precision_recall(retrieved, ep, fr, _labels())
    # retrieved 5: useful ones are ep1 f0, ep1 f1, ep2 f2 -> precision 3/5; useful total 5 -> recall 3/5
    assert q["retrieved_frames"] == 5
    assert q["precision"] == pytest.approx(0.6)
    assert q["recall"] == pytest.approx(0.6)
    assert q["retrieved_per_kind"] == {"noisy_0.3": 2, "random": 1, "recovery": 2}
    nothing = pb.precision_recall(np.zeros(len(ep), bool), ep, fr, _labels())
    assert math.isnan(nothing["precision"]) and nothing["recall"] == 0


def test_tables_render():
    results = [
        {"task": "t", "method": m, "seed": s, "success": v, "retrieve_s": 1, "train_s": 2, "eval_s": 3}
        for m, vals in (("bc_exp", [10, 20]), ("sbr_world_model", [60, 70]))
        for s, v in enumerate(vals)
    ]
    table = "\n".join(pb.success_table(results, ["t"], ["bc_exp", "sbr_world_model"]))
    assert "| SBR (world model) | 65.0 ± 5.0 | 65.0 ± 5.0 | better | – | – |" in table
    assert "| BC-exp | 15.0 ± 5.0 |" in table
    assert "Time" not in table and pb.timing_table(results)[2].startswith("| BC-exp | 2 |")
    gaps = "\n".join(pb.per_task_table(results, ["t"], ["bc_exp", "sbr_world_model"]))
    assert "| SBR (world model) | +50.0 ± 7.1 better |" in gaps and "| BC-exp |" not in gaps


def test_delta_table_compares_auto_with_the_best_fixed_delta_of_its_encoder(monkeypatch):
    variants = {
        "auto": ["--encoder", "world_model", "--delta", "auto"],
        "spread": ["--encoder", "world_model", "--delta", "auto", "--delta-criterion", "expert_spread"],
        "odd": ["--encoder", "world_model", "--delta", "0.9", "--delta-criterion", "expert_spread"],
        "d0.9": ["--encoder", "world_model", "--delta", "0.9"],
        "none_d0.5": ["--encoder", "none", "--delta", "0.5"],
        "agree": ["--encoder", "world_model", "--action-agreement"],
    }
    for name, flags in variants.items():
        monkeypatch.setitem(pb.RETRIEVAL_METHODS, name, flags)
        monkeypatch.setitem(pb.LABELS, name, name)
    runs = {
        "sbr_world_model": ([20, 30], 0.95),
        "d0.9": ([40, 50], 0.9),
        "none_d0.5": ([90, 100], 0.5),
        "agree": ([80, 90], 0.95),
        "ilid": ([70, 80], 0.0),
        "auto": ([30, 34], 0.99),
        "spread": ([10, 12], 0.7),
        "odd": ([99, 99], 0.9),
    }
    results = [
        {"task": "t", "method": m, "seed": s, "success": v, "retrieval": {"delta": d}}
        for m, (vals, d) in runs.items()
        for s, v in enumerate(vals)
    ]
    assert pb.delta_flag("sbr_world_model") == ("world_model", "default")
    assert pb.delta_flag("ilid") is None and pb.delta_flag("agree") is None
    assert pb.delta_flag("odd") is None  # a criterion without --delta auto is not a fixed δ
    table = pb.delta_table(results, ["t"], list(runs))
    # best fixed δ of the world model: d0.9 (45), not none_d0.5 (another encoder), agree (another rule) or odd
    assert table[2] == "| auto | t | d0.9: 45.0 ± 5.0 | 32.0 ± 2.0 | 0.99 | -13.0 ± 5.4 worse |"
    assert table[3] == "| spread | t | d0.9: 45.0 ± 5.0 | 11.0 ± 1.0 | 0.7 | -34.0 ± 5.1 worse |"
    assert len(table) == 4
    assert pb.delta_table(results, ["t"], ["sbr_world_model", "d0.9"]) == []


def test_gap_cell_with_one_seed_or_none():
    assert pb.gap_cell([30.0], [10.0]) == "+20.0 (1 seed)"
    assert pb.gap_cell([], [10.0, 20.0]) == "–"
    assert pb.gap_cell([10.0, 12.0], [10.0, 14.0]) == "-1.0 ± 2.2 no difference"


def test_full_config_covers_the_issue_grid():
    cfg = pb.BenchConfig.load(str(_CONFIG_DIR / "state_full.json"))
    assert cfg.tasks == ["pick-place-v3", "push-v3", "assembly-v3"]
    assert len(cfg.seeds) == 5 and set(cfg.methods) == set(pb.DEFAULT_METHODS)
    assert cfg.sweep_n_expert == [5, 10, 20] and cfg.eval_episodes == 50


def test_run_jobs_runs_each_folder_once_keeps_order_and_reports_failures(tmp_path, monkeypatch):
    calls = []

    def fake_run_one(cfg, task, method, seed, src_root, src_repo, n_expert, work, rerun):
        calls.append((task, method, seed, n_expert))
        if method == "ilid" and seed == 1:
            raise RuntimeError("command failed")
        return {"task": task, "method": method, "seed": seed, "n_expert": n_expert, "success": 50.0}

    monkeypatch.setattr(pb, "run_one", fake_run_one)
    monkeypatch.setattr(pb, "write_report", lambda *a, **k: None)
    cfg = pb.BenchConfig(tasks=["t"], seeds=[0, 1], methods=["bc_exp", "ilid"])
    grid = [
        ("grid", (cfg, "t", m, s, "root", "repo", 20, tmp_path, False)) for s in (0, 1) for m in cfg.methods
    ]
    sweep = [
        ("sweep", (cfg, "t", "bc_exp", s, "root", "repo", n, tmp_path, False))
        for s in (0, 1)
        for n in (5, 20)
    ]
    with pytest.raises(SystemExit, match="1 run"):
        pb.run_jobs(grid + sweep, 2, cfg, tmp_path, "cmd", 0.0, [])
    assert sorted(calls) == sorted(set(calls)) and len(calls) == 6  # the N_e=20 sweep runs are the grid's
    monkeypatch.setattr(pb, "run_one", lambda *a: {"method": a[2], "seed": a[3], "n_expert": a[6]})
    results, swept = pb.run_jobs(grid + sweep, 2, cfg, tmp_path, "cmd", 0.0, [])
    assert [(r["method"], r["seed"]) for r in results] == [
        ("bc_exp", 0),
        ("ilid", 0),
        ("bc_exp", 1),
        ("ilid", 1),
    ]
    assert [(r["n_expert"], r["seed"]) for r in swept] == [(5, 0), (20, 0), (5, 1), (20, 1)]


def test_report_only_reads_finished_runs_and_runs_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(pb, "run_cmd", lambda *a, **k: pytest.fail("--report-only ran a command"))
    work, out = tmp_path / "work", tmp_path / "results"
    for method, success in (("bc_exp", 40.0), ("sbr_world_model", 65.0)):
        run = pb.run_dir_of(work, "push-v3", method, 0, 20)
        run.mkdir(parents=True)
        result = {"task": "push-v3", "method": method, "seed": 0, "n_expert": 20, "success": success}
        (run / "result.json").write_text(json.dumps({**result, "retrieve_s": 0, "train_s": 1, "eval_s": 1}))
    argv = ["--tasks", "push-v3", "--seeds", "0", "1", "--methods", "bc_exp", "sbr_world_model", "ilid"]
    argv += ["--work-dir", str(work), "--results-dir", str(out), "--report-only"]
    assert pb.main(argv) == 0
    report = (out / "policy_benchmark_state.md").read_text()
    assert "| BC-exp | 40.0 |" in report and "| SBR (world model) | 65.0 |" in report
    assert "| ILID-style |" not in report  # no finished run, no row


# Every policy-benchmark config in the folder (prior*.json belong to benchmarks/prior_experiment.py,
# paper_*.json to benchmarks/paper_benchmark.py, whose own test loads them).
_BENCH_CONFIGS = sorted(
    p.stem for p in _CONFIG_DIR.glob("*.json") if not p.stem.startswith(("prior", "paper_"))
)


@pytest.mark.parametrize("name", _BENCH_CONFIGS)
def test_every_benchmark_config_loads(name):
    cfg = pb.BenchConfig.load(str(_CONFIG_DIR / f"{name}.json"))
    assert cfg.name == name and cfg.tasks and cfg.seeds and cfg.jobs >= 1


def test_a_mix_gets_its_own_data_folder(tmp_path):
    cfg = pb.BenchConfig.load(str(_CONFIG_DIR / "state_ne5_detour.json"))
    assert "detour" in cfg.mix
    root, _ = pb.make_data(cfg, "push-v3", tmp_path, generate=False)
    plain, _ = pb.make_data(pb.BenchConfig(n_expert=5), "push-v3", tmp_path, generate=False)
    assert root != plain and root.name.startswith(plain.name + "_m") and "detour" in root.name


def test_method_seeds_give_a_method_its_own_seeds(tmp_path):
    cfg = pb.BenchConfig(tasks=["t"], seeds=[0, 1, 2], methods=["bc_exp", "ilid"], method_seeds={"ilid": [1]})
    jobs = pb.job_list(cfg, {"t": tmp_path}, [], tmp_path, False)
    assert [pb.run_key(a)[1:3] for _, a in jobs] == [("bc_exp", 0), ("bc_exp", 1), ("ilid", 1), ("bc_exp", 2)]


def test_method_seeds_of_an_unknown_method_is_refused(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"methods": ["bc_exp"], "method_seeds": {"bc_ex": [0]}}))
    with pytest.raises(SystemExit, match="method_seeds: unknown methods \\['bc_ex'\\]"):
        pb.BenchConfig.load(str(path))


def test_eval_batch_size_reaches_lerobot_eval(tmp_path, monkeypatch):
    seen = []

    def fake_run_cmd(cmd, log):
        seen.append(cmd)
        (tmp_path / "run" / "eval").mkdir(parents=True)
        (tmp_path / "run" / "eval" / "eval_info.json").write_text(
            json.dumps({"overall": {"pc_success": 30.0}})
        )
        return 1.0

    monkeypatch.setattr(pb, "run_cmd", fake_run_cmd)
    cfg = pb.BenchConfig(eval_episodes=50, eval_batch_size=10)
    assert pb.evaluate(cfg, tmp_path / "ckpt", "push-v3", tmp_path / "run") == (30.0, 1.0)
    assert "--eval.batch_size=10" in seen[0] and "--eval.n_episodes=50" in seen[0]


def _saved_results(path, **config):
    runs = [
        {
            "task": "push-v3",
            "method": m,
            "seed": 0,
            "n_expert": 20,
            "success": v,
            "retrieve_s": 0,
            "train_s": 1,
            "eval_s": 1,
        }
        for m, v in (("bc_exp", 40.0), ("ilid", 30.0))
    ]
    saved_config = {**dataclasses.asdict(pb.BenchConfig()), **config}
    path.write_text(json.dumps({"config": saved_config, "results": runs}))


def test_restore_from_reports_committed_runs_without_running_them(tmp_path, monkeypatch):
    monkeypatch.setattr(pb, "run_cmd", lambda *a, **k: pytest.fail("a restored run ran a command"))
    saved, work, out = tmp_path / "saved.json", tmp_path / "work", tmp_path / "results"
    _saved_results(saved)
    kept = pb.run_dir_of(work, "push-v3", "ilid", 0, 20)
    kept.mkdir(parents=True)
    (kept / "result.json").write_text(
        json.dumps(
            {
                "task": "push-v3",
                "method": "ilid",
                "seed": 0,
                "n_expert": 20,
                "success": 55.0,
                "retrieve_s": 0,
                "train_s": 1,
                "eval_s": 1,
            }
        )
    )
    argv = ["--tasks", "push-v3", "--seeds", "0", "--methods", "bc_exp", "ilid", "--work-dir", str(work)]
    assert pb.main([*argv, "--results-dir", str(out), "--report-only", "--restore-from", str(saved)]) == 0
    restored = json.loads((pb.run_dir_of(work, "push-v3", "bc_exp", 0, 20) / "result.json").read_text())
    assert restored["success"] == 40.0 and restored["restored_from"] == str(saved)
    report = (out / "policy_benchmark_state.md").read_text()
    assert "| BC-exp | 40.0 |" in report and "| ILID-style | 55.0 |" in report  # a run of its own is kept
    assert f"Restored runs (1 from `{saved}`)" in report


def test_restore_from_another_grid_is_refused(tmp_path):
    saved = tmp_path / "saved.json"
    _saved_results(saved, train_steps=123)
    cfg = pb.BenchConfig(tasks=["push-v3"], seeds=[0], methods=["bc_exp"])
    jobs = pb.job_list(cfg, {"push-v3": tmp_path}, [], tmp_path, False)
    with pytest.raises(SystemExit, match="differs in \\['train_steps'\\]"):
        pb.restore_runs(cfg, jobs, tmp_path / "work", saved)
    assert not (tmp_path / "work").exists()


@pytest.mark.parametrize(("method", "trained_on"), [("sbr_expert_part", [1, 4]), ("sbr_world_model", None)])
def test_expert_part_control_trains_on_the_outputs_expert_episodes_alone(
    tmp_path, monkeypatch, method, trained_on
):
    src = tmp_path / "src"
    (src / pb.LABELS_FILE).parent.mkdir(parents=True)
    (src / pb.LABELS_FILE).write_text(json.dumps({"episodes": [{"episode_index": i} for i in range(7)]}))
    report = pb.RetrievalReport(
        segments=[{}] * 5,
        output={"num_frames": 80},
        expert_output_episodes=[{"expert_episode": 1, "output_episode": 4}, {"output_episode": 1}],
    )
    seen = {}
    monkeypatch.setattr(pb, "retrieve", lambda *a: (tmp_path / "out", "out", 2.0))
    monkeypatch.setattr(pb.RetrievalReport, "load", staticmethod(lambda root: report))
    monkeypatch.setattr(pb, "retrieval_quality", lambda root, labels: {"precision": 0.5})
    monkeypatch.setattr(
        pb, "train", lambda cfg, repo, root, episodes, seed, d: (seen.setdefault("ep", episodes), 1.0)
    )
    monkeypatch.setattr(pb, "evaluate", lambda cfg, ckpt, task, d: (40.0, 1.0))
    result = pb.run_one(pb.BenchConfig(), "push-v3", method, 0, src, "src", 2, tmp_path / "work", False)
    assert seen["ep"] == trained_on and result["success"] == 40.0
    assert pb.delta_flag(method) == (None if trained_on else ("world_model", "default"))
    assert (method in pb.DEFAULT_METHODS) == (trained_on is None)


def test_plot_gives_every_method_its_own_colour(tmp_path):
    for n in (3, 10, 14, 20):
        assert len(set(pb.method_colors(n))) == n
    results = [
        {"task": "t", "method": m, "seed": 0, "success": 10.0 * i}
        for i, m in enumerate(["bc_exp", "bc_all", "ilid"])
    ]
    assert pb.plot(results, ["t"], ["bc_exp", "bc_all", "ilid"], tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 0


REMOVED = {
    "v2": {"sbr_auto_spread"},
    "v2_share_tune": {"sbr_share0.5", "sbr_share0.3"},
    "v2_copies_tune": {"sbr_copies0.3", "sbr_copies0.5"},
    "v2_diag": {"sbr_zero_share"},
}


@pytest.mark.parametrize("name", sorted(REMOVED))
def test_configs_of_removed_flags_load_with_those_methods_marked(name):
    cfg = pb.BenchConfig.load(str(_CONFIG_DIR / f"{name}.json"))
    assert set(cfg.removed_methods) == REMOVED[name]
    for method in REMOVED[name]:
        assert method in cfg.methods and cfg.method_variants[method]  # the record stays
        assert pb.LABELS[method].endswith("[removed]") and "issue 27" in cfg.removed_methods[method]


def _write(tmp_path, **values) -> str:
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"name": "c", "tasks": ["push-v3"], **values}))
    return str(path)


def test_a_removed_flag_needs_the_mark_and_a_working_one_refuses_it(tmp_path):
    share = {"sbr_share": ["--encoder", "world_model", "--max-retrieved-share", "0.5"]}
    with pytest.raises(SystemExit, match="removed_methods"):
        pb.BenchConfig.load(_write(tmp_path, methods=["sbr_share"], method_variants=share))
    fine = {"sbr_d9": ["--delta", "0.9"]}
    with pytest.raises(SystemExit, match="still work"):
        pb.BenchConfig.load(_write(tmp_path, method_variants=fine, removed_methods={"sbr_d9": "x"}))
    with pytest.raises(SystemExit, match="not in method_variants"):
        pb.BenchConfig.load(_write(tmp_path, removed_methods={"ghost": "x"}))
    with pytest.raises(SystemExit, match="no-such-flag"):
        pb.BenchConfig.load(_write(tmp_path, method_variants={"typo": ["--no-such-flag", "1"]}))
    with pytest.raises(SystemExit, match="min-expert-frame-share"):
        pb.BenchConfig.load(_write(tmp_path, retrieve_args=["--min-expert-frame-share", "0.3"]))


def test_runs_of_removed_methods_are_kept_when_finished_and_never_started(tmp_path):
    share = {"sbr_share": ["--encoder", "world_model", "--max-retrieved-share", "0.5"]}
    cfg = pb.BenchConfig.load(
        _write(
            tmp_path,
            seeds=[0, 1],
            methods=["bc_exp", "sbr_share"],
            method_variants=share,
            removed_methods={"sbr_share": "gone"},
        )
    )
    jobs = pb.job_list(cfg, {"push-v3": tmp_path}, [], tmp_path, False)
    done = pb.run_dir_of(tmp_path, "push-v3", "sbr_share", 1, cfg.n_expert) / "result.json"
    done.parent.mkdir(parents=True)
    done.write_text("{}")
    kept = [pb.run_key(a)[1:3] for _, a in pb.drop_removed(cfg, jobs, tmp_path)]
    assert kept == [("bc_exp", 0), ("bc_exp", 1), ("sbr_share", 1)]


def test_data_settings_in_the_tree_fill_the_data_keys(tmp_path):
    mix = ["noisy_0.3", "detour"]
    new = pb.BenchConfig.load(_write(tmp_path, data={"generator": {"mix": mix, "image_size": 64}}))
    old = pb.BenchConfig.load(_write(tmp_path, mix=mix, image_size=64))
    assert (new.mix, new.image_size, new.cameras) == (old.mix, old.image_size, old.cameras)
    assert pb.make_data(new, "push-v3", tmp_path, generate=False) == pb.make_data(
        old, "push-v3", tmp_path, generate=False
    )
    longer = pb.BenchConfig.load(_write(tmp_path, data={"generator": {"episode_length": 150}}))
    assert pb.dotted_args(longer.data) == ["--generator.episode_length=150"]
    for data, words in (
        ({"generator": {"mix": mix}}, "both given"),
        ({"generator": {"task": "push-v3"}}, "'tasks'"),
        ({"generator": {"maze": "umaze"}}, "unknown key 'generator.maze'"),
    ):
        with pytest.raises(SystemExit, match=words):
            pb.BenchConfig.load(_write(tmp_path, mix=mix, data=data))
