"""tools/compare_runs.py: runs matched one by one, any difference found, bad folders refused."""

import pandas as pd
import pytest
from conftest import load_tool


@pytest.fixture(scope="module")
def tool():
    return load_tool("compare_runs")


def _runs(change=None):
    rows = []
    for seed in range(3):
        rows.append({"scenario": "dlc-ttc2.0", "controller": "mmppi", "seed": seed, "ttc_used_s": 2.0,
                     "mu_used": 1.0, "speed_used_mps": 27.78, "success": True, "end": "goal",
                     "collision": False, "off_road": False, "loss_of_control": False,
                     "min_clearance_m": 1.2 + 0.01 * seed, "max_abs_sideslip_deg": 4.0,
                     "final_speed_mps": 22.0, "speed_at_first_obstacle_mps": None, "sim_time_s": 7.8,
                     "mode_share_max_brake": 1.0, "modes_active_steps": 90, "solve_mean_ms": 12.0 + seed,
                     "commit": "abc1234"})
    for (seed, key), value in (change or {}).items():
        rows[seed][key] = value
    return pd.DataFrame(rows)


def _folder(tmp_path, name, df, campaign=True):
    folder = tmp_path / name / ("sweep" if campaign else "")
    folder.mkdir(parents=True)
    df.to_csv(folder / "runs.csv", index=False)
    return tmp_path / name


def test_identical_runs_exit_0_and_solve_times_are_not_compared(tool, tmp_path, capsys):
    new = _runs()
    new["solve_mean_ms"] += 5.0  # wall times differ between any two runs
    old_dir, new_dir = _folder(tmp_path, "old", _runs()), _folder(tmp_path, "new", new, campaign=False)
    assert tool.main([str(old_dir), str(new_dir)]) == 0
    assert "identical: 3, changed: 0" in capsys.readouterr().out


def test_a_changed_metric_or_outcome_is_found_and_named(tool, tmp_path, capsys):
    changed = _runs({(1, "min_clearance_m"): 1.2100001})  # the last bits count
    m, _, largest, lines = tool.compare(_runs(), changed)
    assert m["changed"].tolist() == [False, True, False] and largest["min_clearance_m"] > 0
    assert any("changed: dlc-ttc2.0 mmppi seed 1" in line and "min_clearance_m 1.21 -> 1.2100001" in line
               for line in lines)  # exactly, where 4 digits would print the two alike
    flipped = _runs({(2, "success"): False, (2, "end"): "collision", (2, "collision"): True})
    old_dir, new_dir = _folder(tmp_path, "old", _runs()), _folder(tmp_path, "new", flipped)
    assert tool.main([str(old_dir), str(new_dir)]) == 1
    out = capsys.readouterr().out
    assert "changed: 1" in out
    assert "OUTCOME changed: dlc-ttc2.0 mmppi seed 2: success (goal) -> FAIL (collision)" in out
    assert "collision False -> True" in out and "end 'goal' -> 'collision'" in out


def test_a_new_run_without_an_old_one_is_not_identical(tool, tmp_path, capsys):
    old_dir = _folder(tmp_path, "old", _runs().iloc[:2])  # lost seed 2
    new_dir = _folder(tmp_path, "new", _runs())
    assert tool.main([str(old_dir), str(new_dir)]) == 1
    out = capsys.readouterr().out
    assert "without an old run: 1" in out and "no old run: dlc-ttc2.0 mmppi seed 2" in out
    assert tool.main([str(new_dir), str(old_dir)]) == 0  # the old side may hold more runs


def test_bad_folders_and_nothing_to_match_are_refused(tool, tmp_path, capsys):
    assert tool.main([str(tmp_path)]) == 2  # one folder: nothing to compare with
    assert tool.main([str(tmp_path / "none"), str(tmp_path / "none")]) == 2
    assert "not a campaign or sweep folder" in capsys.readouterr().err
    other = _runs().assign(scenario="occlusion")
    old_dir, new_dir = _folder(tmp_path, "old", _runs()), _folder(tmp_path, "new", other)
    assert tool.main([str(old_dir), str(new_dir)]) == 2
    assert "no run of one side matches" in capsys.readouterr().err
    twice = _folder(tmp_path, "twice", pd.concat([_runs(), _runs()]))
    assert tool.main([str(twice), str(new_dir)]) == 2
    assert "one run twice" in capsys.readouterr().err
