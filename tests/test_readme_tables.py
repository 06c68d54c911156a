"""benchmarks/readme_tables.py: every numeric README table is a generated block that matches its data."""

from __future__ import annotations

import copy
import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "benchmarks" / "readme_tables.py")
rt = importlib.util.module_from_spec(_spec)
sys.modules["readme_tables"] = rt
_spec.loader.exec_module(rt)

import evaluate  # noqa: E402  (readme_tables put the repository root on sys.path)

README_TEXT = (ROOT / "README.md").read_text()


def _readme_copy(tmp_path: Path) -> Path:
    path = tmp_path / "README.md"
    path.write_text(README_TEXT)
    return path


# -- markers ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(rt.BLOCKS))
def test_every_block_has_its_markers_once_in_the_readme(name):
    start, end, _ = rt.find_block(README_TEXT, name)
    assert 0 < start < end
    assert f"<!-- generated: {name} (python benchmarks/readme_tables.py {name}) -->" in README_TEXT
    content = README_TEXT[start:end]
    assert sum(c.isdigit() for c in content) > 20  # a table of numbers, not an empty block


def test_the_expected_blocks_exist():
    assert set(rt.BLOCKS) == {"demo", "report-box", "report-reach", "report-obstacle", "report-summary", "envelope", "campaign", "speed",
                              "training-speed", "ray-timing", "omnisafe", "omnisafe-200k"}
    assert rt.expand(["report"]) == ["report-box", "report-reach", "report-obstacle", "report-summary"]
    assert rt.expand(["all"]) == list(rt.BLOCKS)
    assert rt.expand(["speed", "all"])[0] == "speed" and len(rt.expand(["speed", "all"])) == len(rt.BLOCKS)


def test_every_saved_output_exists():
    for source in rt.SOURCES.values():
        assert source.saved.exists(), source.saved


# -- the README equals its saved data --------------------------------------------------------------
@pytest.mark.parametrize("blocks", [["report"], ["campaign"], ["speed"], ["demo"], ["envelope"], ["training-speed"],
                                    ["ray-timing"], ["omnisafe"], ["omnisafe-200k"]])
def test_readme_blocks_are_up_to_date_with_the_saved_runs(blocks, capsys):
    assert rt.main([*blocks, "--saved", "--check"]) == 0, capsys.readouterr().out


def test_check_detects_a_stale_block_and_rewrite_fixes_only_that_block(tmp_path, capsys):
    import json

    saved = json.loads((rt.RESULTS / "throughput.json").read_text())
    none, state = (f"{saved['single'][k]:,.0f}" for k in ("none", "state"))
    readme = _readme_copy(tmp_path)
    start, end, _ = rt.find_block(README_TEXT, "speed")
    block = README_TEXT[start:end]
    assert f"| {none} | {state} |" in block
    stale = README_TEXT[:start] + block.replace(f"| {none} | {state} |", f"| {none} | 99,999,999 |") + README_TEXT[end:]
    readme.write_text(stale)
    assert rt.main(["speed", "--saved", "--check", "--readme", str(readme)]) == 1
    out = capsys.readouterr()
    assert f"-| single env, steps/s | {none} | 99,999,999" in out.out
    assert f"+| single env, steps/s | {none} | {state}" in out.out
    assert "stale: speed" in out.err
    assert readme.read_text() == stale  # --check writes nothing
    assert rt.main(["speed", "--saved", "--readme", str(readme)]) == 0
    assert readme.read_text() == README_TEXT
    assert rt.main(["speed", "--saved", "--check", "--readme", str(readme)]) == 0


def test_indented_block_keeps_its_indent(tmp_path):
    text = "- item:\n\n  <!-- generated: report-summary (cmd) -->\n  old\n  <!-- end: report-summary -->\n- next\n"
    new = rt.replace_block(text, "report-summary", ["```", "a  b", "", "c", "```"])
    assert new == ("- item:\n\n  <!-- generated: report-summary (cmd) -->\n  ```\n  a  b\n\n  c\n  ```\n"
                   "  <!-- end: report-summary -->\n- next\n")
    assert rt.block_diff(new, "report-summary", ["```", "a  b", "", "c", "```"]) == ""


# -- renderers -------------------------------------------------------------------------------------
def test_demo_renderer_is_evaluate_demo_table():
    rows = [evaluate.DemoRow("wall_pusher", "none", 2, 4000, 3100, 2, 0.0),
            evaluate.DemoRow("wall_pusher", "state", 2, 4000, 0, 0, 0.0471)]
    lines = rt.render_demo(rows)
    assert lines == evaluate.demo_table(rows)
    assert lines[0].startswith("| operator        | filter | episodes |")
    assert lines[2] == "| wall_pusher     | none   |        2 |        4000 |                  3100 |                  2 |             0.0% |"
    assert lines[3].endswith("|             4.7% |")


def test_demo_output_round_trips_through_json(tmp_path):
    saved = rt.SOURCES["demo"].load(rt.SOURCES["demo"].saved)
    assert [r.operator for r in saved][:2] == ["wall_pusher", "wall_pusher"] and saved[0].filter == "none"
    doc = json.loads(rt.SOURCES["demo"].saved.read_text())
    assert doc["command"] == "python evaluate.py demo" and doc["episodes"] == 10
    assert all(r.episodes_violating == 0 and r.violating_inner_steps == 0 for r in saved if r.filter == "state")


def _report_data() -> dict:
    return rt.SOURCES["report"].load(rt.SOURCES["report"].saved)


def test_report_cut_is_the_reading_and_table_of_report_md():
    data = _report_data()
    lines = rt.render_report("safeshare/Box-v0")(data)
    assert lines[0].startswith("- Safety: under `state`, 0 of 40 episodes violated")
    blank = lines.index("")
    assert all(ln.startswith("- ") for ln in lines[:blank])
    table = lines[blank + 1:]
    assert table[0].startswith("| operator | filter | violating inner steps |") and "success" in table[0]
    assert len(table) == 2 + 2 * 8  # header, rule, 2 operators x 8 filters
    reach = rt.render_report("safeshare/Reach-v0")(data)
    assert len(reach) - reach.index("") - 1 == 2 + 7 * 8  # 3 scripted operators and the 4 zoo models
    obstacle = rt.render_report("safeshare/Obstacle-v0")(data)
    assert "tracking RMSE" in obstacle[obstacle.index("") + 1] and len(obstacle) - obstacle.index("") - 1 == 2 + 3 * 8
    with pytest.raises(rt.ReadmeTablesError, match=r"no section '## safeshare/Nope-v0'.*Box-v0"):
        rt.render_report("safeshare/Nope-v0")(data)


def test_summary_renderer_uses_the_package_summary_table():
    from evaluation.report import summary_table

    data = _report_data()
    lines = rt.render_summary(data)
    assert lines[0] == lines[-1] == "```"
    assert "\n".join(lines[1:-1]) == summary_table(data["metrics"]["records"])
    assert any(ln.startswith("Box-v0       none") and "40/40" in ln for ln in lines)


def test_campaign_renderer_on_synthetic_totals():
    from evaluation.campaign_report import summary_table

    doc = copy.deepcopy(rt.SOURCES["campaign"].load(rt.SOURCES["campaign"].saved))
    doc["run"].update(command="python evaluate.py campaign --episodes 20 --out /tmp/somewhere --workers 1",
                      wall_time_s=120.0, workers=1)
    doc["config"].update(cases=3, episodes_per_case=8)
    doc["totals"]["filtered"]["violating_inner_steps"] = 7
    lines = rt.render_campaign(doc)
    assert lines[0].startswith("`python evaluate.py campaign --episodes 20 --out DIR --workers 1`: seed 0, 3 cases of 8")
    assert "2 min with 1 worker(s)" in lines[0]
    assert lines[2:] == summary_table(doc)
    assert lines[4].startswith("| filtered | state | 10000 | 20448000 | 7 |")
    doc["run"]["wall_time_s"] = 3.04
    assert "; 3 s with 1 worker(s);" in rt.render_campaign(doc)[0]


def _speed_result(quick: bool) -> dict:
    filters = ["none", "state", "output", "cbf", "projection"]
    res = {
        "single": {"Pendulum-v1": 1000.0, **{f: 100.0 * (i + 1) for i, f in enumerate(filters)}},
        "vector": {"1024": {"CartPoleVectorEnv": 10000.0, **{f: 1000.0 * (i + 1) for i, f in enumerate(filters)}}},
        "cost_us": {f: {"pass": {"us": 0.01234}, "engaged": {"us": 1.5}} for f in filters[1:]},
    }
    if not quick:
        res["ppo"] = {"Pendulum-v1": 50.0, **{f: 100.0 / (i + 1) for i, f in enumerate(filters)}}
    return res


def test_speed_renderer_on_synthetic_results():
    lines = rt.render_speed(_speed_result(quick=False))
    assert lines[0] == "| what | `none` | `state` | `output` | `cbf` | `projection` | reference |"
    assert lines[2] == "| single env, steps/s | 100 | 200 | 300 | 400 | 500 | Pendulum-v1 1,000 |"
    assert lines[3] == "| single env, x Pendulum-v1 | 0.10 | **0.20** | **0.30** | 0.40 | 0.50 | |"
    assert lines[5] == "| vector env N = 1024, x CartPoleVectorEnv | 0.10 | **0.20** | **0.30** | 0.40 | 0.50 | |"
    assert lines[6] == "| batched, us per env per inner step, pass-through | | 0.0123 | 0.0123 | 0.0123 | 0.0123 | |"
    assert lines[8] == "| SB3 PPO on Box-v0, x unfiltered | 1.00 | **0.50** | **0.33** | 0.25 | 0.20 | PPO on Pendulum-v1: 2.00x of it |"
    quick = rt.render_speed(_speed_result(quick=True))
    assert quick == lines[:8]  # --quick times no PPO: no PPO row
    res = _speed_result(quick=True)
    res["vector"] = {1024: res["vector"]["1024"]}  # as main() holds it before the JSON round trip
    assert rt.render_speed(res) == quick


def test_envelope_renderer_gives_the_documented_defaults():
    e = rt.envelope_rows()
    assert e["control_dt"] == 0.005 and e["eta_max"] == pytest.approx(200.0)
    assert e["delta_ratio"] == pytest.approx(0.25) and e["eps_min"] == pytest.approx(0.0309, abs=1e-4)
    lines = rt.render_envelope(e)
    assert "`eta <= 200` (default 5: `eta · control_dt = 0.025`)" in lines[2]
    assert "`eps >= 6.2 · control_dt = 0.031`" in lines[3]
    assert "`delta = eps / 4` (default 0.0125)" in lines[4]
    assert all(ln.count("|") == 4 for ln in lines)  # 3 columns: no stray '|' inside a cell


# -- errors ----------------------------------------------------------------------------------------
def test_unknown_block_is_an_error_listing_the_blocks(capsys):
    assert rt.main(["nope", "--saved", "--check"]) == 2
    err = capsys.readouterr().err
    assert "unknown block 'nope'" in err and "report-box" in err and "groups: report, all" in err


def test_missing_markers_are_an_error(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(README_TEXT.replace("<!-- end: speed -->", ""))
    assert rt.main(["speed", "--saved", "--check", "--readme", str(readme)]) == 2
    assert "no <!-- end: speed --> marker for block 'speed'" in capsys.readouterr().err
    with pytest.raises(rt.ReadmeTablesError, match="more than once"):
        rt.find_block(README_TEXT + "<!-- generated: demo (x) -->\n<!-- end: demo -->\n", "demo")
    with pytest.raises(rt.ReadmeTablesError, match="no <!-- generated: campaign ... --> and <!-- end: campaign -->"):
        rt.find_block("nothing here", "campaign")


def test_missing_or_wrong_input_is_an_error(tmp_path, capsys):
    assert rt.main(["campaign", "--from", str(tmp_path / "absent"), "--check"]) == 2
    assert f"input not found: {tmp_path / 'absent'}" in capsys.readouterr().err
    assert rt.main(["report", "--from", str(tmp_path), "--check"]) == 2
    assert f"input not found: {tmp_path / 'metrics.json'}" in capsys.readouterr().err
    (tmp_path / "metrics.json").write_text(json.dumps({"totals": {}}))
    assert rt.main(["report-box", "--from", str(tmp_path), "--check"]) == 2
    assert f"input not found: {tmp_path / 'report.md'}" in capsys.readouterr().err
    (tmp_path / "report.md").write_text("# a report\n")
    assert rt.main(["report-box", "--from", str(tmp_path / "metrics.json"), "--check"]) == 2
    assert "not an evaluation report's metrics.json" in capsys.readouterr().err
    bad = tmp_path / "t.json"
    bad.write_text("{not json")
    assert rt.main(["speed", "--from", str(bad), "--check"]) == 2
    assert "is not JSON" in capsys.readouterr().err


def test_from_needs_blocks_of_one_source(capsys):
    assert rt.main(["speed", "campaign", "--from", str(rt.SOURCES["speed"].saved), "--check"]) == 2
    assert "--from reads one job's output" in capsys.readouterr().err
    assert rt.main(["envelope", "--from", "x", "--check"]) == 2
    assert "no job (computed here)" in capsys.readouterr().err


# -- training-speed, ray-timing, omnisafe -----------------------------------------------------------
def _stale_check(tmp_path, capsys, name: str, old: str, new: str) -> None:
    """Replacing ``old`` by ``new`` in block ``name`` makes ``--saved --check`` fail; a rewrite fixes it."""
    start, end, _ = rt.find_block(README_TEXT, name)
    block = README_TEXT[start:end]
    assert old in block, (old, block)
    readme = _readme_copy(tmp_path)
    readme.write_text(README_TEXT[:start] + block.replace(old, new, 1) + README_TEXT[end:])
    assert rt.main([name, "--saved", "--check", "--readme", str(readme)]) == 1
    out = capsys.readouterr()
    assert f"stale: {name}" in out.err and new in out.out
    assert rt.main([name, "--saved", "--readme", str(readme)]) == 0
    assert readme.read_text() == README_TEXT


def _training_doc() -> dict:
    return {"env": "safeshare/Box-v0", "steps": 2048, "torch_threads": 1, "started_utc": "2026-12-13 21:30 UTC",
            "machine": {"cpus": 2},
            "rows": [{"filter": f, "train_seconds": 1.0 + i, "process_seconds": 10.04 + i, "load_before": 1.0 + i,
                      "load_after": 2.5} for i, f in enumerate(("none", "state", "output", "cbf", "projection"))]}


def test_training_speed_renderer_on_synthetic_rows():
    lines = rt.render_training_speed(_training_doc())
    assert "load average 1.0 to 5.0 on 2 cores" in lines[0] and "2026-12-13 21:30 UTC" in lines[0]
    assert lines[2] == "| `--filter` | none | state | output | cbf | projection |"
    assert lines[4] == "| s per 2,048 steps | 1.0 | 2.0 | 3.0 | 4.0 | 5.0 |"
    assert lines[5] == "| s for the whole `train.py` process | 10.0 | 11.0 | 12.0 | 13.0 | 14.0 |"


def test_training_speed_stale_block_is_detected(tmp_path, capsys):
    saved = json.loads((rt.RESULTS / "training_speed.json").read_text())
    cells = " | ".join(f"{r['train_seconds']:.1f}" for r in saved["rows"])
    _stale_check(tmp_path, capsys, "training-speed", f"| {cells} |", "| 99.9 | 99.9 | 99.9 | 99.9 | 99.9 |")


def _ray_doc() -> dict:
    def t(s: float) -> dict:
        return {"wall_time_s": s, "process_seconds": s + 12.0, "load_before": 2.0, "load_after": 3.25}

    return {"ray": "2.61.0", "cpus": 2, "finished_utc": "2026-12-13 21:40 UTC",
            "rows": [{"job": "python evaluate.py --episodes 5", "workers_2": t(60.2), "ray": t(70.6)},
                     {"job": "python evaluate.py campaign --episodes 200", "workers_2": t(30.0), "ray": t(41.0)}]}


def test_ray_timing_renderer_on_synthetic_rows():
    lines = rt.render_ray_timing(_ray_doc())
    assert "Ray 2.61.0" in lines[0] and "load average 2.0 to 3.2" in lines[0]
    assert lines[2] == "| job | `--workers 2` | `--backend ray` |"
    assert lines[4] == "| `python evaluate.py --episodes 5` | 60 s (72 s) | 71 s (83 s) |"
    assert lines[5] == "| `python evaluate.py campaign --episodes 200` | 30 s (42 s) | 41 s (53 s) |"


def test_ray_timing_stale_block_is_detected(tmp_path, capsys):
    saved = json.loads((rt.RESULTS / "ray_timing.json").read_text())
    local = saved["rows"][0]["workers_2"]
    cell = f"| {local['wall_time_s']:.0f} s ({local['process_seconds']:.0f} s) |"
    _stale_check(tmp_path, capsys, "ray-timing", cell, "| 9999 s (9999 s) |")


def _fake_omnisafe_runs(root: Path) -> Path:
    """Two finished runs of one arm, one unfinished, one not evaluated: OmniSafe's layout."""
    header = "Metrics/EpRet,Metrics/EpCost,TotalEnvSteps,SafeShare/EpIntervenedSteps,Metrics/LagrangeMultiplier"
    epochs = {0: ["-10,4,2000,1,0.5", "-8,2,4000,3,0.25"], 1: ["-12,6,2000,1,0.5", "-6,0,4000,5,0.0"],
              2: ["-9,1,2000,1,0.5"], 3: ["-7,1,2000,1,0.5", "-5,1,4000,1,0.5"]}
    for seed, rows in epochs.items():
        d = root / "ppolag-state" / "PPOLag-{safeshare" / "Box-state-v0}" / f"seed-{seed:03d}-2026-12-13-20-00-00"
        d.mkdir(parents=True)
        (d / "progress.csv").write_text("\n".join([header, *rows]) + "\n")
        (d / "config.json").write_text(json.dumps({"train_cfgs": {"total_steps": 4000}}))
        if seed != 3:
            (root / "runs").mkdir(exist_ok=True)
            (root / "runs" / f"ppolag-state-seed{seed}.json").write_text(json.dumps({"result": {
                "eval_ep_ret": -5.0 - seed, "eval_ep_cost": 0.0, "eval_episodes": 10, "wall_time_s": 100.0 + 20 * seed}}))
    return root


def test_omnisafe_summary_reads_progress_csv_and_skips_unfinished_runs(tmp_path):
    s = rt.omnisafe_summary(_fake_omnisafe_runs(tmp_path / "runs_dir"))
    assert [(r["arm"], r["seed"]) for r in s["runs"]] == [("ppolag-state", 0), ("ppolag-state", 1)]
    r0 = s["runs"][0]
    assert (r0["algo"], r0["env_id"], r0["steps"], r0["epochs"]) == ("PPOLag", "safeshare/Box-state-v0", 4000, 2)
    assert (r0["train_ep_ret"], r0["train_ep_cost"], r0["train_ep_cost_mean_all_epochs"]) == (-8.0, 2.0, 3.0)
    assert r0["train_intervened_steps"] == 3.0 and r0["lagrange_multiplier"] == 0.25 and r0["wall_time_s"] == 100.0
    assert {(k["seed"], k["why"]) for k in s["skipped"]} == {(2, "unfinished"), (3, "no runs/*.json (not evaluated)")}
    lines = rt.render_omnisafe(s)
    assert lines[2] == ("| ppolag-state | PPOLag | `safeshare/Box-state-v0` | 2 | 4000 | -7.0 ± 1.0 | 1.0 ± 1.0 "
                        "| 3.0 ± 0.0 | -5.5 ± 0.5 | 0.0 ± 0.0 | 4.0 ± 1.0 | 110 ± 10 s |")
    with pytest.raises(rt.ReadmeTablesError, match="no finished omnisafe_compare.py run"):
        (tmp_path / "empty").mkdir()
        rt.omnisafe_summary(tmp_path / "empty")


def test_omnisafe_from_runs_dir_saves_the_summary_the_saved_block_reads(tmp_path, capsys):
    runs = _fake_omnisafe_runs(tmp_path / "runs_dir")
    readme = tmp_path / "README.md"
    readme.write_text("<!-- generated: omnisafe (x) -->\n<!-- end: omnisafe -->\n")
    out = tmp_path / "omnisafe.json"
    assert rt.main(["omnisafe", "--from", str(runs), "--save", str(out), "--readme", str(readme)]) == 0
    assert json.loads(out.read_text()) == rt.omnisafe_summary(runs)
    assert rt.main(["omnisafe", "--from", str(out), "--check", "--readme", str(readme)]) == 0
    assert "| ppolag-state | PPOLag |" in readme.read_text()
    assert rt.main(["speed", "--saved", "--save", str(out)]) == 2
    assert "--save writes the OmniSafe summary" in capsys.readouterr().err


def test_omnisafe_saved_summary_is_of_real_runs_and_gives_the_readme_table(tmp_path, capsys):
    saved = json.loads((rt.RESULTS / "omnisafe.json").read_text())
    assert len(saved["runs"]) == 12 and not saved["skipped"]
    assert {r["arm"] for r in saved["runs"]} == set(rt.OMNISAFE_ARMS)
    assert all(r["epochs"] == 25 and r["steps"] == 50000 for r in saved["runs"])
    row = next(ln for ln in rt.render_omnisafe(saved) if ln.startswith("| ppo-state |"))
    _stale_check(tmp_path, capsys, "omnisafe", row, row.replace("| 0.0 ± 0.0 |", "| 9.9 ± 0.0 |", 1))


def test_omnisafe_200k_block_is_the_compact_table_of_its_saved_runs(tmp_path, capsys):
    saved = json.loads((rt.RESULTS / "omnisafe_200k.json").read_text())
    assert [(r["arm"], r["seed"], r["steps"]) for r in saved["runs"]] == [("ppolag-none", 0, 200000),
                                                                         ("ppo-state", 0, 200000)]
    lines = rt.BLOCKS["omnisafe-200k"].render(saved)
    assert lines[0].startswith("| arm | steps | EpRet (last epoch) |") and "algorithm" not in lines[0]
    assert all(ln.count("|") == 10 for ln in lines) and "±" not in "".join(lines)  # one seed: no spread
    _stale_check(tmp_path, capsys, "omnisafe-200k", lines[3], lines[3].replace(" 0.0 |", " 7.7 |", 1))


def test_saved_runs_older_than_the_code_are_stale(tmp_path, monkeypatch):
    """Issue 25 item 7: --saved --check names a saved run whose commit predates a change of the code."""
    import readme_freshness as fresh

    run = tmp_path / "report"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps({"settings": {"git_commit": "61ad75e723aab5b783c986eba30a05863788df1f"}}))
    assert fresh.saved_commit(run) == "61ad75e723aab5b783c986eba30a05863788df1f"
    assert fresh.saved_commit(tmp_path / "missing.json") is None
    assert fresh.code_changes("0" * 40) is None  # git cannot tell: no claim
    monkeypatch.setattr(fresh, "code_changes", lambda commit, *a, **k: ["evaluation/report.py"])
    (note,) = fresh.stale_runs([("report", run)])
    assert note.startswith("report: the saved run") and "from 61ad75e723" in note and "evaluation/report.py" in note
    monkeypatch.setattr(fresh, "code_changes", lambda commit, *a, **k: [])
    assert fresh.stale_runs([("report", run)]) == []
