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
    assert set(rt.BLOCKS) == {"demo", "report-box", "report-obstacle", "report-summary", "envelope", "campaign", "speed"}
    assert rt.expand(["report"]) == ["report-box", "report-obstacle", "report-summary"]
    assert rt.expand(["all"]) == list(rt.BLOCKS)
    assert rt.expand(["speed", "all"])[0] == "speed" and len(rt.expand(["speed", "all"])) == len(rt.BLOCKS)


def test_every_saved_output_exists():
    for source in rt.SOURCES.values():
        assert source.saved.exists(), source.saved


# -- the README equals its saved data --------------------------------------------------------------
@pytest.mark.parametrize("blocks", [["report"], ["campaign"], ["speed"], ["demo"], ["envelope"]])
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
    assert lines[0].startswith("- Safety: under `state`, 0 of 80 episodes violated")
    blank = lines.index("")
    assert all(ln.startswith("- ") for ln in lines[:blank])
    table = lines[blank + 1:]
    assert table[0].startswith("| operator | filter | violating inner steps |") and "success" in table[0]
    assert len(table) == 2 + 4 * 5  # header, rule, 4 operators x 5 filters
    obstacle = rt.render_report("safeshare/Obstacle-v0")(data)
    assert "tracking RMSE" in obstacle[obstacle.index("") + 1] and len(obstacle) - obstacle.index("") - 1 == 2 + 3 * 5
    with pytest.raises(rt.ReadmeTablesError, match=r"no section '## safeshare/Nope-v0'.*Box-v0"):
        rt.render_report("safeshare/Nope-v0")(data)


def test_summary_renderer_uses_the_package_summary_table():
    from safeshare_env.evaluation.report import summary_table

    data = _report_data()
    lines = rt.render_summary(data)
    assert lines[0] == lines[-1] == "```"
    assert "\n".join(lines[1:-1]) == summary_table(data["metrics"]["records"])
    assert any(ln.startswith("Box-v0       none                     80/80") for ln in lines)


def test_campaign_renderer_on_synthetic_totals():
    from safeshare_env.evaluation.safety_campaign import summary_table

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
