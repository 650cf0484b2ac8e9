"""tools/sample_study.py: its variant syntax, how it names a run's end, its table and its figure."""

import pytest
from conftest import load_tool


@pytest.fixture(scope="module")
def study():
    return load_tool("sample_study")


def _run(scenario, controller, success, **kw):
    return {"scenario": scenario, "controller": controller, "success": success, "end": kw.pop("end", "goal"),
            "stopped_clear_s": None, "wall_time_s": 3.0, **kw}


def test_a_variant_names_a_controller_and_its_settings(study):
    assert study.parse_variant("no-modes=mmppi:mode_split=[1,0,0,0];temperature=30") == (
        "no-modes", "mmppi", {"mode_split": [1, 0, 0, 0], "temperature": 30})
    for bad in ("no-modes", "no-modes=mmppi", "=mmppi:temperature=3", "x=mmppi:"):
        with pytest.raises(ValueError, match="LABEL=CONTROLLER:KEY=VALUE"):
            study.parse_variant(bad)


def test_each_failure_is_named_by_its_worst_event(study):
    assert study.outcome(_run("a", "b", True)) == "success"
    assert study.outcome(_run("a", "b", False, collision=True, off_road=True)) == "collision"
    assert study.outcome(_run("a", "b", False, off_road=True)) == "off road"
    stop = _run("a", "b", False, end="timeout")
    assert study.outcome(stop) == "timeout"
    stop["stopped_clear_s"] = 5.0
    assert study.outcome(stop) == "time-out after a stop, way clear"


def test_the_table_counts_per_scenario_controller_and_k(study, tmp_path):
    scen = study.DEMO_SCENARIOS[0]
    rows = {32: [_run(scen, "mmppi", True), _run(scen, "mmppi", False, off_road=True),
                 _run(scen, "mppi", False, collision=True), _run(scen, "mppi", False, collision=True)],
            2600: [_run(scen, "mmppi", True), _run(scen, "mmppi", True),
                   _run(scen, "mppi", True), _run(scen, "mppi", True)]}
    text = study.table(rows, ("mmppi", "mppi"))
    assert "| K = 32 | K = 2600 |" in text
    assert f"| {scen} | mmppi | 1/2 [0.09, 0.91]; 1 off road | 2/2 [0.34, 1.00] |" in text
    assert f"| {scen} | mppi | 0/2 [0.00, 0.66]; 2 collision | 2/2 [0.34, 1.00] |" in text
    assert "| all four | mppi | 0/2 [0.00, 0.66] | 2/2 [0.34, 1.00] |" in text
    assert study.figure(rows, ("mmppi", "mppi"), tmp_path / "k.png").stat().st_size > 1000
