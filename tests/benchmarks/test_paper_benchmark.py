"""The paper-regime benchmark: its configs, the MLP protocol, the report, and one tiny run end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.mlp_protocol import MLPConfig, TrainingFrames, train_mlp
from benchmarks.paper_benchmark import METHODS, PaperConfig, main, resume_from
from benchmarks.paper_report import score_table, task_means, verdict_table

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "benchmark"


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("paper_*.json")), ids=lambda p: p.name)
def test_committed_paper_configs_load(path):
    cfg = PaperConfig.load(path)
    assert cfg.tasks and set(cfg.methods) <= set(METHODS) and cfg.comment


def test_unknown_config_keys_are_refused(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"name": "x", "regime": "maze", "tasks": ["umaze"], "stepz": 3}))
    with pytest.raises(SystemExit, match="stepz"):
        PaperConfig.load(path)


def test_resume_from_fills_the_cache_and_never_overwrites(tmp_path):
    cfg = PaperConfig(name="x", regime="maze", tasks=["umaze"], work_dir=str(tmp_path / "work"))
    run = {"task": "umaze", "method": "sbr", "seed": 3, "score": 1.0, "scores_by_steps": {"5": 1.0}}
    saved = tmp_path / "paper_x.json"
    saved.write_text(json.dumps({"config": {"name": "x", "data_seed": 0}, "results": [run]}))
    assert resume_from(cfg, saved) == 1
    cached = tmp_path / "work" / "runs" / "umaze" / "sbr" / "seed3" / "result.json"
    assert json.loads(cached.read_text()) == run
    cached.write_text(json.dumps(run | {"score": 2.0}))
    assert resume_from(cfg, saved) == 0 and json.loads(cached.read_text())["score"] == 2.0
    saved.write_text(json.dumps({"config": {"name": "other", "data_seed": 0}, "results": [run]}))
    with pytest.raises(SystemExit) as exc:
        resume_from(cfg, saved)
    assert exc.value.code == 2


def _frames(n: int, seed: int) -> TrainingFrames:
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(n, 4)).astype(np.float32)
    return TrainingFrames(states, np.tanh(states[:, :2]), np.ones(n, dtype=np.float32))


def test_weight_zero_frames_change_nothing():
    base = _frames(64, 0)
    junk = _frames(32, 1)
    padded = TrainingFrames(
        np.concatenate([base.states, junk.states]),
        np.concatenate([base.actions, -junk.actions]),
        np.concatenate([base.weights, np.zeros(32, dtype=np.float32)]),
    )
    config = MLPConfig(hidden=16, steps=30, batch_size=16)
    a, b = train_mlp(base, config, seed=3)[30], train_mlp(padded, config, seed=3)[30]
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)


def test_training_fits_the_weighted_frames():
    frames = _frames(256, 0)
    policy = train_mlp(frames, MLPConfig(hidden=64, steps=400, batch_size=64), seed=0, eval_at=[1])
    start, end = policy[1], policy[400]
    err = [
        float(np.mean((np.stack([p.act(s) for s in frames.states]) - frames.actions) ** 2))
        for p in (start, end)
    ]
    assert end is not start and err[1] < 0.2 * err[0]


def _results(gap: float) -> list[dict]:
    out = []
    for seed, noise in enumerate((-1.0, 0.0, 1.0, 0.5, -0.5)):
        for task in ("umaze", "medium"):
            out.append({"task": task, "method": "bc_exp", "seed": seed, "score": 50.0 + noise})
            out.append({"task": task, "method": "sbr", "seed": seed, "score": 50.0 + gap + noise})
    return out


def test_verdicts_follow_two_standard_errors():
    tasks, methods = ["umaze", "medium"], ["bc_exp", "sbr"]
    assert task_means(_results(0.0), tasks, "sbr") == pytest.approx([49.0, 50.0, 51.0, 50.5, 49.5])
    assert "better" in "\n".join(verdict_table(_results(20.0), tasks, methods))
    assert "worse" in "\n".join(verdict_table(_results(-20.0), tasks, methods))
    assert "no difference" in verdict_table(_results(0.3), tasks, methods)[-1]
    assert "70.0 ± 0.4 (5)" in "\n".join(score_table(_results(20.0), tasks, methods))


@pytest.mark.slow
def test_tiny_maze_run_end_to_end(tmp_path):
    cfg = {
        "name": "tiny", "regime": "maze", "tasks": ["umaze"], "n_expert": 2, "n_imperfect": 6, "seeds": [0],
        "methods": ["bc_exp", "sbr_none"], "mlp": {"hidden": 32, "steps": 40}, "eval_at": [20],
        "eval_episodes": 2, "work_dir": str(tmp_path / "work"), "data_args": ["--episode-length", "300"],
    }  # fmt: skip
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(cfg))
    assert main(["--config", str(path), "--results-dir", str(tmp_path / "results")]) == 0
    report = json.loads((tmp_path / "results" / "paper_tiny.json").read_text())
    by_method = {r["method"]: r for r in report["results"]}
    assert set(by_method) == {"bc_exp", "sbr_none"}
    assert set(by_method["sbr_none"]["scores_by_steps"]) == {"20", "40"}
    assert by_method["sbr_none"]["retrieval"]["retrieved_frames"] > 0
    assert by_method["sbr_none"]["train_frames"] > by_method["bc_exp"]["train_frames"]
    assert (tmp_path / "results" / "paper_tiny.png").exists()
    assert "The paper's Table I" in (tmp_path / "results" / "paper_tiny.md").read_text()


@pytest.mark.slow
def test_tiny_maze_run_with_baku_through_lerobot_train(tmp_path):
    cfg = {
        "name": "tinybaku", "regime": "maze", "tasks": ["umaze"], "n_expert": 2, "n_imperfect": 2,
        "seeds": [0],
        "methods": ["bc_exp"], "trainer": "baku", "baku": {"steps": 4, "batch_size": 4}, "eval_at": [2],
        "eval_episodes": 1, "work_dir": str(tmp_path / "work"), "data_args": ["--episode-length", "100"],
    }  # fmt: skip
    path = tmp_path / "tinybaku.json"
    path.write_text(json.dumps(cfg))
    assert main(["--config", str(path), "--results-dir", str(tmp_path / "results")]) == 0
    (result,) = json.loads((tmp_path / "results" / "paper_tinybaku.json").read_text())["results"]
    assert result["trainer"] == "baku" and set(result["scores_by_steps"]) == {"2", "4"}
    ckpt = tmp_path / "work" / "runs" / "umaze" / "bc_exp" / "seed0" / "train" / "checkpoints" / "000004"
    assert (ckpt / "pretrained_model" / "config.json").exists()


def test_metaworld_mlp_evaluation_counts_successes():
    from benchmarks.metaworld_mlp_eval import evaluate_mlp
    from lerobot_sbr.sim.metaworld_sim import MetaWorldTask
    from lerobot_sbr.sim.mlp_policy import MLPPolicy

    class Scripted:  # MetaWorld's own expert, so the rate is known to be high
        def __init__(self) -> None:
            self.sim = MetaWorldTask("reach-v3", 150)

        def act(self, obs):
            return self.sim.expert_action(obs)

    idle = MLPPolicy(np.zeros(39), np.ones(39), 4, hidden=8)
    for p in idle.net.parameters():
        torch.nn.init.zeros_(p)
    assert evaluate_mlp("reach-v3", Scripted(), 3, seed=0, episode_length=150) == pytest.approx(100.0)
    assert evaluate_mlp("reach-v3", idle, 3, seed=0, episode_length=150) < 100.0


def _make_dataset_command(cfg: PaperConfig, monkeypatch, tmp_path) -> list[str]:
    """The make-dataset arguments ``data_root`` runs for the config's first task."""
    import benchmarks.paper_benchmark as pb

    calls = []
    monkeypatch.setattr(pb, "run_cmd", lambda cmd, log: calls.append(cmd))
    monkeypatch.setattr(pb, "REPO", tmp_path)
    pb.data_root(cfg, cfg.tasks[0])
    assert len(calls) == 1 and calls[0][1] == "make-dataset"
    return [str(a) for a in calls[0][2:]]


def test_data_in_the_tree_makes_the_data_the_old_data_args_made(tmp_path, monkeypatch):
    from dataclasses import replace

    from lerobot_sbr.sim.command import config_from_args

    new = PaperConfig.load(CONFIG_DIR / "paper_cloned.json")
    assert new.data == {"generator": {"mix": ["cloned"], "image_size": 0}} and not new.data_args
    old = replace(new, data={}, data_args=["--mix", "cloned", "--image-size", "0"])
    parsed = [config_from_args(_make_dataset_command(c, monkeypatch, tmp_path)) for c in (new, old)]
    a, b = (p.generator.generator_config(p.seed) for p in parsed)
    assert a == b and a.mix == ("bc_rollout", "demo") and a.image_size == 0 and a.n_expert == new.n_expert
    assert parsed[0].output == parsed[1].output


@pytest.mark.parametrize(
    "regime, data, words",
    [
        ("cloned", {"generator": {"n_expert": 3}}, ["generator.n_expert", "'n_expert'"]),
        ("cloned", {"generator": {"maze": "umaze"}}, ["unknown key 'generator.maze'"]),
        ("maze", {"generator": {"image_size": 0}}, ["unknown key 'generator.image_size'"]),
        ("maze", {"seed": 4}, ["'data_seed'"]),
        ("cloned", {"generator": {"image_size": "0"}}, ["must be an integer"]),
        ("cloned", ["--mix", "cloned"], ["must be a mapping"]),
    ],
)
def test_bad_data_settings_are_refused_on_load(tmp_path, regime, data, words):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"name": "x", "regime": regime, "tasks": ["umaze"], "data": data}))
    with pytest.raises(SystemExit) as exc:
        PaperConfig.load(path)
    for word in words:
        assert word in str(exc.value)
