"""Animation of a run and the static HTML report: every linked file exists, the HTML parses."""

from html.parser import HTMLParser
from pathlib import Path

import pytest

from scenarios.report import markdown_to_html, write_report
from scenarios.runner import run_one

VOID = {"meta", "img", "br", "hr", "link", "input"}


class Checker(HTMLParser):
    """Collects the links and checks that every non-void tag is closed in order."""

    def __init__(self):
        super().__init__()
        self.stack, self.links, self.errors = [], [], []

    def handle_starttag(self, tag, attrs):
        self.links += [v for k, v in attrs if k in ("href", "src")]
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
        else:
            self.stack.pop()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "dlc-low-mu" / "mppi"
    run_one("dlc-low-mu", "mppi", samples=256, out_dir=out, verbose=False)
    return out


def test_animation_of_a_run(run_dir):
    from PIL import Image

    from scenarios.animate import animate_run

    paths = animate_run(run_dir, every=20, mp4=False)
    assert paths == [run_dir / "animation.gif"]
    with Image.open(paths[0]) as gif:
        assert gif.n_frames >= 3 and gif.size[0] > 500
    with pytest.raises(ValueError, match="not a run directory"):
        animate_run(run_dir.parent)


def test_report_links_exist_and_html_parses(run_dir):
    root = run_dir.parents[1]
    (root / "README.md").write_text("# Demo\n\nSome `code` and **bold**.\n\n| a | b |\n|---|---|\n"
                                    "| 1 | 2 |\n\n```sh\nmmppi demo\n```\n\n* one\n* two <and> more\n")
    page = write_report(root, "test report")
    text = page.read_text()
    checker = Checker()
    checker.feed(text)
    checker.close()
    assert not checker.errors and checker.stack == [], (checker.errors, checker.stack)
    assert checker.links, "the report links nothing"
    for link in checker.links:
        assert not link.startswith(("/", "http")), link  # relative: the folder can be shared as it is
        assert (root / link).is_file(), link
    assert "snapshots.png" in text and "summary.json" in text and "<table>" in text
    assert "&lt;and&gt;" in text  # text is escaped


def test_markdown_subset():
    out = markdown_to_html("## T\n\n| x |\n|---|\n| `y` |\n")
    assert out == "<h3>T</h3>\n<table><tr><th>x</th></tr><tr><td><code>y</code></td></tr></table>"
    with pytest.raises(ValueError, match="not a directory"):
        write_report(Path("/nonexistent/dir"))


def test_a_scenario_files_run_animates_from_its_own_copy(tmp_path):
    # `mmppi animate RUN_DIR` of a scenario file's run needed --scenario FILE (or failed on a moved file)
    import json
    import shutil

    from scenarios import catalog
    from scenarios.animate import animate_run

    road = tmp_path / "my-road.toml"
    shutil.copyfile(catalog.DATA_DIR / "curve.toml", road)
    out = tmp_path / "run"
    run_one(str(road), "mppi", samples=48, out_dir=out, verbose=False)
    road.unlink()  # moved away after the run
    assert (out / "scenario.toml").is_file()
    assert json.loads((out / "summary.json").read_text())["scenario_file"]["path"] == str(road.resolve())
    assert animate_run(out, every=40, mp4=False) == [out / "animation.gif"]
    run_one("curve", "mppi", samples=48, out_dir=out, verbose=False)  # a built-in's run in the same folder
    assert not (out / "scenario.toml").exists()
    assert "scenario_file" not in json.loads((out / "summary.json").read_text())


def test_a_rerun_from_the_run_folders_own_scenario_copy_keeps_it(tmp_path):
    # the stale-copy clean-up deleted the input file itself, then failed copying it
    import shutil

    from scenarios import catalog

    out = tmp_path / "run"
    out.mkdir()
    shutil.copyfile(catalog.DATA_DIR / "curve.toml", out / "scenario.toml")
    (out / "scenario.toml.bak").write_text("mine")
    run_one(str(out / "scenario.toml"), "mppi", samples=48, out_dir=out, verbose=False)
    assert (out / "scenario.toml").read_bytes() == (catalog.DATA_DIR / "curve.toml").read_bytes()
    assert (out / "scenario.toml.bak").read_text() == "mine"  # not ours to remove


def test_a_run_without_user_files_removes_an_earlier_runs_copies(tmp_path):
    # `mmppi demo` / run_one(user=None) left an earlier run's settings.toml beside its own summary
    out = tmp_path / "run"
    out.mkdir()
    (out / "settings.toml").write_text("[mppi]\ntemperature = 30.0\n")
    run_one("curve", "mppi", samples=48, out_dir=out, verbose=False)
    assert not (out / "settings.toml").exists()
