"""Outputs appear whole or not at all: herdflow.atomic and the writers built on it."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import make_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from herdflow import atomic
from herdflow.atomic import atomic_dir, atomic_file, atomic_path
from herdflow.errors import OutputError
from herdflow.field import FieldParams, PotentialField
from herdflow.scenario import load_scenario, save_scenario
from herdflow.scenario.config import scenarios_config_from_params
from stages.scenarios import write_scenario_set

REPO_PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"
# tmp_path is reused across hypothesis examples; each example cleans up after itself.
REUSED_TMP_PATH = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


class WriterFailed(Exception):
    """Raised by a test writer halfway through its output."""


def listing(folder: Path) -> dict[str, bytes | None]:
    """Every path under ``folder`` with its bytes (None for a folder): a snapshot to compare."""
    return {str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes()) for p in sorted(folder.rglob("*"))}


# ---------------------------------------------------------------------------------------
# files


@REUSED_TMP_PATH
@given(text=st.text())
def test_any_text_round_trips_and_nothing_else_is_left(tmp_path, text):
    out = tmp_path / "out.txt"
    out.write_text("an older output", encoding="utf-8")
    with atomic_file(out, "w", encoding="utf-8", newline="") as stream:
        stream.write(text)
    with out.open(encoding="utf-8", newline="") as stream:  # no newline translation either way
        assert stream.read() == text
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    out.unlink()


@REUSED_TMP_PATH
@given(data=st.binary())
def test_any_bytes_round_trip(tmp_path, data):
    out = tmp_path / "out.bin"
    with atomic_file(out, "wb") as stream:
        stream.write(data)
    assert out.read_bytes() == data
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
    out.unlink()


@pytest.mark.parametrize("error", [WriterFailed, KeyboardInterrupt])
def test_a_file_write_that_fails_midway_leaves_the_older_output_and_no_stray_file(tmp_path, error):
    out = tmp_path / "out.json"
    out.write_text("older")
    before = listing(tmp_path)
    with pytest.raises(error):
        with atomic_file(out) as stream:
            stream.write("half of the new")
            stream.flush()  # the partial content is on disk when the writer fails
            raise error()
    assert listing(tmp_path) == before


@pytest.mark.parametrize("error", [WriterFailed, KeyboardInterrupt])
def test_a_path_writer_that_fails_after_creating_a_partial_file_leaves_nothing(tmp_path, error):
    out = tmp_path / "field.npz"
    out.write_bytes(b"older")
    before = listing(tmp_path)
    with pytest.raises(error):
        with atomic_path(out) as tmp:
            tmp.write_bytes(b"partial")
            raise error()
    assert listing(tmp_path) == before


def test_a_path_writer_that_writes_nothing_fails_and_leaves_the_older_output(tmp_path):
    out = tmp_path / "out.png"
    out.write_bytes(b"older")
    with pytest.raises(FileNotFoundError):
        with atomic_path(out):
            pass
    assert listing(tmp_path) == {"out.png": b"older"}


def test_the_temporary_is_a_hidden_sibling_that_keeps_the_suffix_last(tmp_path):
    out = tmp_path / "demos.npz"
    with atomic_path(out) as first:
        first.write_bytes(b"")
    with atomic_path(out) as second:
        second.write_bytes(b"")
    for tmp in (first, second):
        assert tmp.parent == tmp_path and tmp.name.startswith(".demos.tmp-") and tmp.suffix == ".npz"
        assert f"-{os.getpid()}-" in tmp.name
    assert first != second  # a random part: two writes of one output never share a temporary


@pytest.mark.parametrize("name, suffix", [("field.npz", None), ("field", ".npz"), ("field.bin", ".npz")])
def test_np_savez_writes_exactly_the_output_when_the_temporary_keeps_its_suffix(tmp_path, name, suffix):
    """np.savez appends .npz to a name without it: the temporary must end in .npz."""
    out = tmp_path / name
    with atomic_path(out, suffix=suffix) as tmp:
        assert tmp.suffix == ".npz"
        np.savez(tmp, x=np.arange(4))
    assert [p.name for p in tmp_path.iterdir()] == [name]
    with np.load(out) as data:
        assert data["x"].tolist() == [0, 1, 2, 3]


def test_savefig_picks_the_format_from_the_temporary_suffix(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    try:
        with atomic_path(tmp_path / "picture.png") as tmp:
            fig.savefig(tmp)
    finally:
        plt.close(fig)
    assert (tmp_path / "picture.png").read_bytes().startswith(b"\x89PNG")
    assert [p.name for p in tmp_path.iterdir()] == ["picture.png"]


def test_atomic_file_writes_only(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        with atomic_file(tmp_path / "x", "a"):
            pass
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------
# folders


MARKER = f"out/{atomic.OWNER_MARKER}"


def written_by_herdflow(out: Path, *names: str) -> None:
    """Make ``out`` a folder herdflow wrote, holding ``names`` (each file holds its name)."""
    with atomic_dir(out) as tmp:
        for name in names:
            (tmp / name).write_text(name)


def test_a_new_folder_replaces_an_older_one_as_a_whole(tmp_path):
    out = tmp_path / "out"
    written_by_herdflow(out)
    (out / "stale.csv").write_text("from an earlier run")
    with atomic_dir(out) as tmp:
        assert tmp.is_dir() and not any(tmp.iterdir()) and tmp.name.startswith(".out.tmp-")
        assert (out / "stale.csv").exists()  # the older output stays readable while the new is built
        (tmp / "fresh.csv").write_text("new")
    assert set(listing(tmp_path)) == {"out", "out/fresh.csv", MARKER}
    assert json.loads((tmp_path / MARKER).read_text()) == {"written_by": atomic.DEFAULT_WRITER}


def test_an_empty_folder_is_filled(tmp_path):
    (tmp_path / "out").mkdir()
    with atomic_dir(tmp_path / "out") as tmp:
        (tmp / "a").write_text("1")
    assert set(listing(tmp_path)) == {"out", "out/a", MARKER}


def test_a_folder_gets_ordinary_permissions(tmp_path):
    with atomic_dir(tmp_path / "out"):
        pass
    probe = tmp_path / "probe"
    probe.mkdir()  # what a plain mkdir gives under this umask
    assert (tmp_path / "out").stat().st_mode == probe.stat().st_mode


def test_a_folder_never_replaces_a_file_of_the_same_name(tmp_path):
    (tmp_path / "out").write_text("a file")
    with pytest.raises(OutputError, match="is a file"):
        with atomic_dir(tmp_path / "out"):
            raise AssertionError("the block must not run")
    assert listing(tmp_path) == {"out": b"a file"}


def test_a_folder_herdflow_did_not_write_is_refused_whole(tmp_path):
    out = tmp_path / "out"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    before = listing(tmp_path)
    with pytest.raises(OutputError, match=f"no {atomic.OWNER_MARKER}"):
        with atomic_dir(out):
            raise AssertionError("the block must not run")
    assert listing(tmp_path) == before


def test_a_folder_another_command_wrote_is_refused(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out, writer="herdflow scenarios generate") as tmp:
        (tmp / "map.yaml").write_text("kept")
    before = listing(tmp_path)
    with pytest.raises(OutputError, match="output of `herdflow scenarios generate`, not of `herdflow report`"):
        with atomic_dir(out, writer="herdflow report"):
            raise AssertionError("the block must not run")
    assert listing(tmp_path) == before


def test_a_folder_that_stopped_being_herdflows_during_the_block_is_not_replaced(tmp_path):
    out = tmp_path / "out"
    written_by_herdflow(out, "a")
    with pytest.raises(OutputError):
        with atomic_dir(out) as tmp:
            (tmp / "a").write_text("new")
            (out / atomic.OWNER_MARKER).unlink()  # e.g. someone put their own folder there meanwhile
    assert set(listing(tmp_path)) == {"out", "out/a"}


def test_a_link_is_refused_and_what_it_points_to_kept(tmp_path):
    target = tmp_path / "target"
    written_by_herdflow(target, "a")
    (tmp_path / "out").symlink_to(target)
    with pytest.raises(OutputError, match="is a link"):
        with atomic_dir(tmp_path / "out"):
            raise AssertionError("the block must not run")
    assert (tmp_path / "out").is_symlink() and (target / "a").read_text() == "a"


@pytest.mark.parametrize("error", [WriterFailed, KeyboardInterrupt])
def test_a_folder_write_that_fails_midway_leaves_the_older_folder_and_no_stray_one(tmp_path, error):
    out = tmp_path / "out"
    written_by_herdflow(out)
    (out / "cells").mkdir(parents=True)
    (out / "cells" / "a.json").write_text("older")
    before = listing(tmp_path)
    with pytest.raises(error):
        with atomic_dir(out) as tmp:
            (tmp / "cells").mkdir()
            (tmp / "cells" / "a.json").write_text("half of the new")
            raise error()
    assert listing(tmp_path) == before


def test_a_failed_swap_puts_the_older_folder_back(tmp_path, monkeypatch):
    out = tmp_path / "out"
    written_by_herdflow(out, "a")
    before = listing(tmp_path)
    real_replace = os.replace
    calls = []

    def second_rename_fails(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:  # the first moves the older folder aside, the second swaps in
            raise OSError("disk trouble")
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", second_rename_fails)
    with pytest.raises(OSError, match="disk trouble"):
        with atomic_dir(out) as tmp:
            (tmp / "a").write_text("new")
    assert listing(tmp_path) == before


@REUSED_TMP_PATH
@given(
    names=st.lists(st.text(alphabet="abcdefghij-_", min_size=1, max_size=8), unique=True, max_size=5),
    fail=st.booleans(),
)
def test_a_folder_is_either_the_new_one_whole_or_the_old_one_untouched(tmp_path, names, fail):
    out = tmp_path / "out"
    written_by_herdflow(out, "old.txt")
    before = listing(tmp_path)
    try:
        with atomic_dir(out) as tmp:
            for name in names:
                (tmp / name).write_text(name)
            if fail:
                raise WriterFailed()
    except WriterFailed:
        pass
    after = listing(tmp_path)
    if fail:
        assert after == before
    else:
        assert after == {"out": None, MARKER: after[MARKER], **{f"out/{n}": n.encode() for n in names}}
    atomic._remove(out)


# ---------------------------------------------------------------------------------------
# real writers, with a failure injected


def small_scenarios_config():
    params = yaml.safe_load(REPO_PARAMS.read_text())
    params["scenarios"].update(
        {"lattice_goals": [1], "pachinko_goals": [], "three_layer_gaps": [], "perturbed_per_variant": 0}
    )
    return scenarios_config_from_params(params)


def test_a_scenario_set_whose_contact_sheet_fails_leaves_the_older_set_and_no_temporary(tmp_path, monkeypatch):
    from herdflow.scenario import draw

    out = tmp_path / "scenarios"
    cfg = small_scenarios_config()
    write_scenario_set(cfg, out)
    before = listing(tmp_path)

    def half_a_picture(scenarios, path):
        Path(path).write_bytes(b"\x89PNG half")
        raise WriterFailed("the picture could not be finished")

    monkeypatch.setattr(draw, "contact_sheet", half_a_picture)
    with pytest.raises(WriterFailed):
        write_scenario_set(cfg, out)
    assert listing(tmp_path) == before
    assert [p.name for p in tmp_path.rglob(".*")] == [atomic.OWNER_MARKER]  # no hidden temporary anywhere


def test_a_scenario_file_whose_write_fails_leaves_the_older_file(tmp_path, monkeypatch):
    from herdflow.scenario import schema

    path = tmp_path / "map.yaml"
    save_scenario(make_scenario(), path)
    before = listing(tmp_path)
    # A lone surrogate cannot be encoded: the write raises once the temporary file exists.
    monkeypatch.setattr(schema, "dump_scenario", lambda scenario: "name: \udcff\n")
    with pytest.raises(UnicodeEncodeError):
        save_scenario(make_scenario(name="other"), path)
    assert listing(tmp_path) == before
    assert load_scenario(path).name == "test-fence"


def test_a_field_whose_npz_fails_midway_leaves_no_temporary(tmp_path, monkeypatch, fence_scenario):
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.35, gamma=11.0, delta=0.4))
    field.save(tmp_path / "field.npz")
    before = listing(tmp_path)

    def half_an_npz(file, **arrays):
        Path(file).write_bytes(b"PK half")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", half_an_npz)
    with pytest.raises(KeyboardInterrupt):
        field.save(tmp_path / "field.npz")
    assert listing(tmp_path) == before
