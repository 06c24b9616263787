"""The N_e figure from benchmark JSONs (no training)."""

import json

import pytest

from benchmarks import ne_figure


def _write(path, runs, sweep=()):
    path.write_text(json.dumps({"results": list(runs), "sweep": list(sweep)}))
    return path


def _run(task, method, seed, n, success):
    return {"task": task, "method": method, "seed": seed, "n_expert": n, "success": success}


def test_table_and_figure_join_benchmarks_per_n_expert(tmp_path):
    a = _write(
        tmp_path / "a.json", [_run("push-v3", m, s, 5, 10.0 * s) for m in ("bc_exp", "x") for s in (1, 2)]
    )
    b = _write(tmp_path / "b.json", [_run("push-v3", "bc_exp", s, 10, 40.0 + s) for s in (1, 2, 3)])
    c = _write(tmp_path / "c.json", [_run("reach-v3", "bc_exp", 0, 5, 1.0)])  # one N_e only: not drawn
    out = tmp_path / "fig" / "ne"
    assert ne_figure.main([str(a), str(b), str(c), "--methods", "bc_exp", "--out", str(out)]) == 0
    md = out.with_suffix(".md").read_text()
    assert "| push-v3 | BC-exp | 15.0 ± 5.0 (2) | 42.0 ± 0.6 (3) |" in md
    assert "reach-v3" not in md and out.with_suffix(".png").stat().st_size > 0


def test_a_run_in_two_files_counts_once(tmp_path):
    run = _run("push-v3", "bc_exp", 0, 5, 20.0)
    a = _write(tmp_path / "a.json", [run], sweep=[run])
    assert len(ne_figure.load_runs([a, a])) == 1


def test_nothing_to_draw_is_said(tmp_path):
    a = _write(tmp_path / "a.json", [_run("push-v3", "bc_exp", 0, 5, 20.0)])
    with pytest.raises(SystemExit, match="No task has runs at two N_e"):
        ne_figure.main([str(a), "--out", str(tmp_path / "ne")])
