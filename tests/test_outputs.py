"""Outputs: a command replaces only a folder it wrote, and checks every output before its work.

Every case runs the real command line (``stages.cli.main``, as the ``herdflow`` script
does) and looks at the one error line, the exit code and what is left on disk.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest
import yaml
from conftest import make_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from herdflow.atomic import OWNER_MARKER, check_folder_writable, check_output_dir, check_writable
from herdflow.errors import OutputError
from herdflow.scenario import save_scenario
from stages import cli

REPO_PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
# /proc takes no new files, not even from root: the tester's unwritable place.
needs_proc = pytest.mark.skipif(not Path("/proc/self").exists(), reason="no /proc on this system")


def herdflow(args: list[str], monkeypatch, capsys) -> tuple[int, str]:
    """Run ``herdflow ARGS``; its exit code and what it printed on stderr."""
    monkeypatch.setattr(sys, "argv", ["herdflow", *map(str, args)])
    with pytest.raises(SystemExit) as info:
        cli.main()
    return info.value.code, capsys.readouterr().err


def one_error_line(err: str, path, option: str = "--out") -> bool:
    """Whether ``err`` is the house's one line naming the output ``path`` and ``option``."""
    return err.startswith(f"error: {path}: {option}: ") and len(err.strip().splitlines()) == 1


def listing(folder: Path) -> dict[str, bytes | None]:
    """Every path under ``folder`` with its bytes (None for a folder)."""
    return {str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes()) for p in sorted(folder.rglob("*"))}


def small_params(path: Path) -> Path:
    """The repository's params with a one-map scenario set (generated in about a second)."""
    params = yaml.safe_load(REPO_PARAMS.read_text())
    params["scenarios"].update(
        {"lattice_goals": [1], "pachinko_goals": [], "three_layer_gaps": [], "perturbed_per_variant": 0}
    )
    path.write_text(yaml.safe_dump(params))
    return path


def someone_elses_folder(path: Path) -> Path:
    """A folder with an unrelated file and sub-folder in it."""
    (path / "photos").mkdir(parents=True)
    (path / "photos" / "cat.jpg").write_bytes(b"\xff\xd8 a cat")
    (path / "thesis.tex").write_text("three years of work")
    return path


@pytest.fixture
def scenario_file(tmp_path) -> Path:
    path = tmp_path / "map.yaml"
    save_scenario(make_scenario(), path)
    return path


def must_not_run(*args, **kwargs):
    raise AssertionError("the work started before the output was checked")


# ---------------------------------------------------------------------------------------
# folders: replaced only when herdflow wrote them


def folder_commands(tmp_path: Path, scenario_file: Path, out: Path) -> dict[str, list]:
    """Every command that replaces ``out`` (or, for evaluate, a sub-folder of it) as a whole."""
    return {
        "scenarios generate": ["scenarios", "generate", "--params", small_params(tmp_path / "p.yaml"), "--out", out],
        "field optimize": ["field", "optimize", scenario_file, "--params", REPO_PARAMS, "--out", out],
        "report": ["report", "--eval", tmp_path / "eval", "--params", REPO_PARAMS, "--out", out],
    }


@pytest.mark.parametrize("command", ["scenarios generate", "field optimize", "report"])
def test_a_folder_herdflow_did_not_write_is_refused_and_left_whole(
    tmp_path, scenario_file, monkeypatch, capsys, command
):
    out = someone_elses_folder(tmp_path / "mine")
    before = listing(out)
    monkeypatch.setattr("herdflow.field.optimize.optimize_field", must_not_run)
    code, err = herdflow(folder_commands(tmp_path, scenario_file, out)[command], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, out) and "did not write" in err and "remove it" in err
    assert listing(out) == before


@pytest.mark.parametrize("command", ["scenarios generate", "field optimize", "report"])
def test_an_existing_file_is_never_turned_into_a_folder(tmp_path, scenario_file, monkeypatch, capsys, command):
    out = tmp_path / "keep.yaml"
    out.write_text("mine: true\n")
    monkeypatch.setattr("herdflow.field.optimize.optimize_field", must_not_run)
    code, err = herdflow(folder_commands(tmp_path, scenario_file, out)[command], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, out) and "is a file" in err
    assert out.read_text() == "mine: true\n"


def test_scenarios_generate_refuses_a_copy_of_the_params_file_as_its_output(tmp_path, monkeypatch, capsys):
    params = small_params(tmp_path / "params-copy.yaml")
    before = params.read_bytes()
    code, err = herdflow(["scenarios", "generate", "--params", params, "--out", params], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, params)
    assert params.read_bytes() == before


@pytest.mark.parametrize("command", ["scenarios generate", "field optimize", "report"])
@pytest.mark.parametrize("out", [".", ".."])
def test_the_current_folder_and_its_parent_are_refused(tmp_path, scenario_file, monkeypatch, capsys, command, out):
    here = tmp_path / "work" / "here"
    here.mkdir(parents=True)
    (here / "notes.txt").write_text("kept")
    monkeypatch.chdir(here)
    monkeypatch.setattr("herdflow.field.optimize.optimize_field", must_not_run)
    args = folder_commands(tmp_path, scenario_file, Path(out))[command]
    before = listing(tmp_path)
    code, err = herdflow(args, monkeypatch, capsys)
    assert code == 2 and one_error_line(err, out) and "current folder" in err
    assert listing(tmp_path) == before


def test_the_filesystem_root_and_the_home_folder_are_refused(tmp_path, monkeypatch, capsys):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    params = small_params(tmp_path / "params.yaml")
    for out, reason in ((Path(Path.cwd().anchor), "filesystem root"), (home, "home folder"), (tmp_path, "home")):
        code, err = herdflow(["scenarios", "generate", "--params", params, "--out", out], monkeypatch, capsys)
        assert code == 2 and one_error_line(err, out) and reason in err
    assert home.is_dir() and not any(home.iterdir())


def test_a_folder_herdflow_wrote_is_refused_when_it_holds_the_params_file(tmp_path, monkeypatch, capsys):
    out = tmp_path / "scenarios"
    params = small_params(tmp_path / "params.yaml")
    assert herdflow(["scenarios", "generate", "--params", params, "--out", out], monkeypatch, capsys)[0] == 0
    inside = small_params(out / "params.yaml")  # the user keeps the params beside the maps
    code, err = herdflow(["scenarios", "generate", "--params", inside, "--out", out], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, out) and "holds the input" in err
    assert inside.is_file()


def test_a_folder_written_by_another_command_is_refused(tmp_path, monkeypatch, capsys):
    scenarios = tmp_path / "scenarios"
    params = small_params(tmp_path / "params.yaml")
    assert herdflow(["scenarios", "generate", "--params", params, "--out", scenarios], monkeypatch, capsys)[0] == 0
    before = listing(scenarios)
    code, err = herdflow(["report", "--eval", tmp_path / "eval", "--out", scenarios], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, scenarios) and "herdflow scenarios generate" in err
    assert listing(scenarios) == before


def test_a_folder_herdflow_wrote_is_replaced_as_a_whole_by_a_second_run(tmp_path, monkeypatch, capsys):
    out = tmp_path / "scenarios"
    args = ["scenarios", "generate", "--params", small_params(tmp_path / "params.yaml"), "--out", out]
    assert herdflow(args, monkeypatch, capsys)[0] == 0
    (out / "stale.yaml").write_text("from an earlier run")
    assert herdflow(args, monkeypatch, capsys)[0] == 0
    assert not (out / "stale.yaml").exists() and (out / "lattice-goal1.yaml").is_file()
    assert "herdflow scenarios generate" in (out / OWNER_MARKER).read_text()


def test_an_empty_folder_is_filled(tmp_path, monkeypatch, capsys):
    out = tmp_path / "scenarios"
    out.mkdir()
    args = ["scenarios", "generate", "--params", small_params(tmp_path / "params.yaml"), "--out", out]
    assert herdflow(args, monkeypatch, capsys)[0] == 0
    assert (out / "lattice-goal1.yaml").is_file()


def test_evaluate_refuses_a_sub_folder_it_did_not_write_before_any_episode(tmp_path, monkeypatch, capsys):
    out = tmp_path / "eval"
    mine = someone_elses_folder(out / "lattice-complex-rule")
    before = listing(out)
    monkeypatch.setattr("herdflow.evaluate.cells.run_cells", must_not_run)
    args = ["evaluate", "--params", REPO_PARAMS, "--out", out, "--group", "lattice", "--method", "complex-rule"]
    code, err = herdflow(args, monkeypatch, capsys)
    assert code == 2 and one_error_line(err, mine) and "did not write" in err
    assert listing(out) == before


def test_evaluate_leaves_the_other_sub_folders_of_its_shared_output_alone(tmp_path, monkeypatch, capsys):
    """The parent is shared by several stages: a file beside the sub-folders does not stop a run."""
    out = tmp_path / "eval"
    someone_elses_folder(out)
    before = listing(out)
    args = ["evaluate", "--params", REPO_PARAMS, "--out", out, "--group", "lattice", "--method", "complex-rule"]
    code, err = herdflow(args + ["--scenarios", tmp_path / "none"], monkeypatch, capsys)
    # Past the output check: the run stops at the next one, its missing maps.
    assert code == 2 and "--out" not in err and "no such file" in err
    assert listing(out) == before


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    names=st.lists(
        st.text(alphabet="abcxyz.-_", min_size=1, max_size=8).filter(lambda n: n not in (".", "..", OWNER_MARKER)),
        min_size=1,
        max_size=4,
        unique=True,
    )
)
def test_any_folder_without_the_marker_is_refused_and_unchanged(tmp_path, names):
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    for name in names:
        (out / name).write_text(name)
    before = listing(tmp_path)
    with pytest.raises(OutputError, match="did not write"):
        check_output_dir(out, "--out")
    assert listing(tmp_path) == before
    for name in names:
        (out / name).unlink()


# ---------------------------------------------------------------------------------------
# every output checked before the work


@needs_proc
def test_rollout_checks_its_json_and_recording_before_any_episode(scenario_file, monkeypatch, capsys):
    monkeypatch.setattr("herdflow.evaluate.runner.run_rollout", must_not_run)
    base = ["rollout", scenario_file, "--method", "complex-rule", "--episodes", 10**7]
    for option, path in (("--json", "/proc/x.json"), ("--record", "/proc/x.rrd")):
        code, err = herdflow(base + [option, path], monkeypatch, capsys)
        assert code == 2 and one_error_line(err, path, option)


@needs_proc
def test_evaluate_checks_its_output_before_any_episode(monkeypatch, capsys):
    monkeypatch.setattr("herdflow.evaluate.cells.run_cells", must_not_run)
    args = ["evaluate", "--params", REPO_PARAMS, "--out", "/proc/ev", "--group", "lattice", "--method", "complex-rule"]
    code, err = herdflow(args, monkeypatch, capsys)
    assert code == 2 and one_error_line(err, "/proc/ev/lattice-complex-rule")


@needs_proc
def test_field_optimize_checks_its_output_before_the_search(scenario_file, monkeypatch, capsys):
    monkeypatch.setattr("herdflow.field.optimize.optimize_field", must_not_run)
    code, err = herdflow(
        ["field", "optimize", scenario_file, "--params", REPO_PARAMS, "--out", "/proc/f"], monkeypatch, capsys
    )
    assert code == 2 and one_error_line(err, "/proc/f")


@needs_proc
def test_bench_checks_its_json_before_measuring(monkeypatch, capsys):
    monkeypatch.setattr("herdflow.bench.run_benchmarks", must_not_run)
    code, err = herdflow(["bench", "--json", "/proc/x.json"], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, "/proc/x.json", "--json")


@needs_proc
@pytest.mark.parametrize("command", [["scenario", "show"], ["field", "show"], ["env", "show"]])
def test_a_picture_that_cannot_be_written_is_one_line(scenario_file, monkeypatch, capsys, command):
    monkeypatch.setattr("herdflow.env.picture.save_env_picture", must_not_run)
    code, err = herdflow([*command, scenario_file, "--out", "/proc/x.png"], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, "/proc/x.png")


@pytest.mark.parametrize("command", [["scenario", "show"], ["field", "show"], ["env", "show"]])
def test_a_picture_is_not_written_over_a_folder_nor_below_a_file(tmp_path, scenario_file, monkeypatch, capsys, command):
    folder = tmp_path / "pics.png"
    folder.mkdir()
    (tmp_path / "a-file").write_text("kept")
    for out in (folder, tmp_path / "a-file" / "x.png"):
        code, err = herdflow([*command, scenario_file, "--out", out], monkeypatch, capsys)
        assert code == 2 and one_error_line(err, out)
    assert folder.is_dir() and not any(folder.iterdir()) and (tmp_path / "a-file").read_text() == "kept"


def test_check_writable_leaves_no_probe_and_creates_no_parent(tmp_path):
    check_writable(tmp_path / "new" / "deeper" / "x.json", "--json")
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------
# --params that is not a readable file


@pytest.mark.parametrize(
    "command",
    [
        ["scenarios", "generate", "--out", "OUT"],
        ["rollout", "MAP", "--method", "complex-rule"],
        ["field", "optimize", "MAP", "--out", "OUT"],
        ["field", "show", "MAP", "--out", "OUT.png"],
        ["env", "show", "MAP", "--out", "OUT.png"],
        ["evaluate", "--out", "OUT"],
        ["report", "--out", "OUT"],
    ],
)
def test_params_that_is_a_folder_is_one_line(tmp_path, scenario_file, monkeypatch, capsys, command):
    folder = tmp_path / "settings"
    folder.mkdir()
    args = [str(tmp_path / a) if a.startswith("OUT") else scenario_file if a == "MAP" else a for a in command]
    code, err = herdflow([*args, "--params", folder], monkeypatch, capsys)
    assert code == 2 and err == f"error: {folder}: (file): is a folder; give the parameters file (a YAML file)\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.yaml", "settings"]


def test_params_that_cannot_be_read_is_one_line(tmp_path, monkeypatch, capsys):
    params = small_params(tmp_path / "locked.yaml")
    real_read_text = Path.read_text

    def permission_denied(self, *args, **kwargs):
        if self == params:
            raise PermissionError(13, "Permission denied", str(self))
        return real_read_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "read_text", permission_denied)
    code, err = herdflow(["scenarios", "generate", "--params", params, "--out", tmp_path / "out"], monkeypatch, capsys)
    assert code == 2 and err == f"error: {params}: (file): cannot be read (Permission denied)\n"
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------
# more outputs checked before the work


@needs_proc
def test_view_checks_its_screenshot_before_the_viewer_starts(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("herdflow.record.viewer.screenshot", must_not_run)
    code, err = herdflow(["view", tmp_path / "run.rrd", "--screenshot", "/proc/x.png"], monkeypatch, capsys)
    assert code == 2 and one_error_line(err, "/proc/x.png", "--screenshot")


@needs_proc
def test_a_bad_recording_path_stops_the_rollout_before_its_json_is_written(
    tmp_path, scenario_file, monkeypatch, capsys
):
    monkeypatch.setattr("herdflow.evaluate.runner.run_rollout", must_not_run)
    json_out = tmp_path / "out" / "run.json"
    args = ["rollout", scenario_file, "--method", "complex-rule", "--json", json_out, "--record", "/proc/x.rrd"]
    code, err = herdflow(args, monkeypatch, capsys)
    assert code == 2 and one_error_line(err, "/proc/x.rrd", "--record")
    assert not (tmp_path / "out").exists()


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder its owner may not write in (root may: these tests then say nothing)."""
    if os.geteuid() == 0:
        pytest.skip("root writes in a read-only folder")
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    yield folder
    folder.chmod(0o755)


def test_outputs_under_a_read_only_folder_are_refused_before_the_work(
    tmp_path, scenario_file, read_only_folder, monkeypatch, capsys
):
    for target in ("herdflow.evaluate.runner.run_rollout", "herdflow.evaluate.cells.run_cells"):
        monkeypatch.setattr(target, must_not_run)
    monkeypatch.setattr("herdflow.field.optimize.optimize_field", must_not_run)
    rollout = ["rollout", scenario_file, "--method", "complex-rule"]
    cases = [
        (rollout + ["--json", read_only_folder / "x.json"], read_only_folder / "x.json", "--json"),
        (rollout + ["--record", read_only_folder / "new" / "x.rrd"], read_only_folder / "new" / "x.rrd", "--record"),
        (
            ["evaluate", "--params", REPO_PARAMS, "--out", read_only_folder / "ev", "--group", "lattice"],
            read_only_folder / "ev" / "lattice-complex-rule",  # the first of the group's folders
            "--out",
        ),
        (
            ["field", "optimize", scenario_file, "--params", REPO_PARAMS, "--out", read_only_folder / "f"],
            read_only_folder / "f",
            "--out",
        ),
        (
            ["scenarios", "generate", "--params", small_params(tmp_path / "p.yaml"), "--out", read_only_folder / "s"],
            read_only_folder / "s",
            "--out",
        ),
        (["scenario", "show", scenario_file, "--out", read_only_folder / "x.png"], read_only_folder / "x.png", "--out"),
    ]
    for args, path, option in cases:
        code, err = herdflow(args, monkeypatch, capsys)
        assert code == 2 and one_error_line(err, path, option) and "nothing can be created" in err, err
    assert not any(read_only_folder.iterdir())


# ---------------------------------------------------------------------------------------
# a folder written into (a training run's): check_folder_writable


@needs_proc
def test_check_folder_writable_refuses_a_file_a_link_to_one_and_an_unwritable_place(tmp_path):
    (tmp_path / "a-file").write_text("kept")
    (tmp_path / "a-link").symlink_to(tmp_path / "a-file")
    (tmp_path / "a-dangling-link").symlink_to(tmp_path / "nowhere")
    for path, reason in (
        (tmp_path / "a-file", "is a file"),
        (tmp_path / "a-link", "is a file"),
        (tmp_path / "a-dangling-link", "is a file"),
        (tmp_path / "a-file" / "run", "is a file, not a folder"),
        (Path("/proc/run"), "nothing can be created"),
        (Path("/proc/self"), "nothing can be created"),
    ):
        with pytest.raises(OutputError, match=reason) as info:
            check_folder_writable(path, "--out")
        assert str(info.value).startswith(f"{path}: --out: ")
    assert (tmp_path / "a-file").read_text() == "kept"


def test_check_folder_writable_accepts_a_folder_or_a_new_path_and_leaves_nothing(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "model.zip").write_bytes(b"kept")
    before = listing(tmp_path)
    check_folder_writable(tmp_path / "run", "--out")
    check_folder_writable(tmp_path / "new" / "run", "--out")
    assert listing(tmp_path) == before


def test_check_folder_writable_refuses_a_read_only_folder(read_only_folder):
    with pytest.raises(OutputError, match="nothing can be created"):
        check_folder_writable(read_only_folder, "--out")
    with pytest.raises(OutputError, match="nothing can be created"):
        check_folder_writable(read_only_folder / "run", "--out")


# ---------------------------------------------------------------------------------------
# DVC: a stage's outputs written by a herdflow older than the marker


def dvc_stage_outs(stage: dict, item: str) -> list[str]:
    """The paths a dvc.yaml stage declares (outs, metrics, plots) for one foreach/matrix item."""
    body = stage.get("do", stage)
    paths = []
    for kind in ("outs", "metrics", "plots"):
        for entry in body.get(kind, []):
            paths += list(entry) if isinstance(entry, dict) else [entry]
    # A foreach over a mapping (evaluate-dqn over eval.dqn_models) names its outputs by ${key}.
    return [
        p.replace("${item.experiment}-${item.method}", item).replace("${item}", item).replace("${key}", item)
        for p in paths
    ]


@pytest.mark.parametrize(
    ("stage", "item", "folder", "written"),
    [
        ("field", "lattice-goal1", "data/fields/lattice-goal1", "field"),
        ("evaluate", "lattice-complex-rule", "data/eval/lattice-complex-rule", "evaluate"),
        ("evaluate-dqn", "lattice", "data/eval/lattice-dqn", "evaluate"),
        ("scenarios", "", "data/scenarios", "scenarios"),
        ("report", "", "data/report", "report"),
    ],
)
def test_dvc_repro_replaces_the_outputs_of_an_older_herdflow(tmp_path, stage, item, folder, written):
    """An older herdflow's output has no marker, but ``dvc repro`` deletes a stage's declared
    outputs before running it: what is left is absent or empty, which the stage fills."""
    from stages import evaluate, field

    stages = yaml.safe_load((REPO_PARAMS.parent / "dvc.yaml").read_text())["stages"]
    assert "persist" not in yaml.safe_dump(stages[stage])  # DVC deletes every out before the command
    declared = dvc_stage_outs(stages[stage], item)
    names = {
        "field": [field.FIELD_JSON, field.SWEEP_CSV, field.SWEEP_BETA_CSV, field.SWEEP_REPULSION_CSV]
        + [field.FIELD_NPZ, field.FIELD_PNG],
        # dvc.yaml's evaluate writes its recordings under --recordings, outside the folder.
        "evaluate": [evaluate.CELLS_DIR, evaluate.METRICS_JSON, evaluate.SUMMARY_CSV],
        "scenarios": ["lattice-goal1.yaml", "contact-sheet.png"],
        "report": ["report.md", "fig5_goals.png"],
    }[written]
    out = tmp_path / folder
    out.mkdir(parents=True)
    for name in names:  # what the older herdflow wrote there, marker-less
        (out / name).write_text("older")
    with pytest.raises(OutputError, match="did not write"):
        check_output_dir(out, "--out", f"herdflow {written}")  # run by hand, it is refused
    for path in declared:  # as dvc repro does before the stage's command (no out persists)
        target = tmp_path / path
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink()
    assert not out.exists() or not any(out.iterdir())  # every file the stage writes is declared
    check_output_dir(out, "--out", f"herdflow {written}")


def test_env_show_with_a_field_that_is_a_folder_is_one_line_and_no_picture(
    tmp_path, scenario_file, monkeypatch, capsys
):
    folder = tmp_path / "fields"
    folder.mkdir()
    out = tmp_path / "env.png"
    args = ["env", "show", scenario_file, "--out", out, "--params", REPO_PARAMS, "--field", folder]
    code, err = herdflow(args, monkeypatch, capsys)
    assert code == 2 and err == f"error: {folder}: is a folder; give a field.json\n"
    assert not out.exists()


@pytest.mark.parametrize("length", [240, 300])  # too long for the temporary beside it; for the name itself
def test_a_name_too_long_is_one_line_before_the_work(tmp_path, scenario_file, monkeypatch, capsys, length):
    monkeypatch.setattr("herdflow.evaluate.runner.run_rollout", must_not_run)
    monkeypatch.chdir(tmp_path)
    params = small_params(tmp_path / "p.yaml")
    for args, out, option in (
        (["rollout", scenario_file, "--method", "complex-rule", "--json"], "j" * length + ".json", "--json"),
        (["scenario", "show", scenario_file, "--out"], "s" * length + ".png", "--out"),
        (["scenarios", "generate", "--params", params, "--out"], "g" * length, "--out"),
    ):
        code, err = herdflow([*args, out], monkeypatch, capsys)
        assert code == 2 and one_error_line(err, out, option) and "too long" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.yaml", "p.yaml"]
