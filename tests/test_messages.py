"""What the CLI's lines say: files by the path the user gave, counts in their number."""

from __future__ import annotations

import json

import pytest
from conftest import make_scenario, run_main
from hypothesis import given
from hypothesis import strategies as st

from herdflow.scenario import save_scenario
from herdflow.words import counted


@given(n=st.integers(0, 10**6), noun=st.sampled_from(["episode", "cell", "scenario", "attempt"]))
def test_a_count_takes_the_singular_only_for_one(n, noun):
    assert counted(n, noun) == (f"{n} {noun}" if n == 1 else f"{n} {noun}s")
    assert counted(n, "sheep", "sheep") == f"{n} sheep"


def _write_inputs(root):
    (root / "sub").mkdir()
    (root / "sub" / "bad.yaml").write_text("version: 1\nname: [unclosed\n")
    (root / "sub" / "field.json").write_text(json.dumps({"alpha": 1.0}))
    save_scenario(make_scenario(), root / "sub" / "map.yaml")


# (arguments, the start of the one line on stderr): each names the file as it was given.
BAD_FILES = [
    (["scenario", "check", "sub/bad.yaml"], "error: sub/bad.yaml: (document): not valid YAML"),
    (["scenario", "check", "sub/none.yaml"], "error: sub/none.yaml: (file): no such file"),
    (["scenarios", "generate", "--params", "sub/none.yaml", "--out", "out"], "error: sub/none.yaml: (file): "),
    (
        ["rollout", "sub/map.yaml", "--method", "strombom", "--params", "sub/bad.yaml"],
        "error: sub/bad.yaml: (document): ",
    ),
    (["rollout", "sub/map.yaml", "--method", "field-flow", "--model", "sub/field.json"], "error: sub/field.json: "),
    (["rollout", "sub/map.yaml", "--method", "field-flow", "--model", "sub/none.json"], "error: sub/none.json: "),
]


@pytest.mark.parametrize(
    ("args", "start"), BAD_FILES, ids=[" ".join(a[:2]) + f" {i}" for i, (a, _) in enumerate(BAD_FILES)]
)
def test_a_bad_file_is_named_by_the_path_given(args, start, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _write_inputs(tmp_path)
    code, _out, err = run_main(args, monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(start), err


def test_a_good_file_is_named_by_the_path_given(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _write_inputs(tmp_path)
    code, out, _err = run_main(["scenario", "check", "sub/map.yaml"], monkeypatch, capsys)
    assert code in (0, None) and out.startswith("ok: sub/map.yaml: ")


@pytest.mark.parametrize("episodes", [1, 2])
def test_the_rollout_summary_counts_episodes_and_seeds_in_their_number(episodes, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no params.yaml: the built-in defaults
    save_scenario(make_scenario(), tmp_path / "map.yaml")
    args = ["rollout", "map.yaml", "--method", "complex-rule", "--episodes", str(episodes), "--max-steps", "5"]
    code, out, err = run_main([*args, "--sheep", "3", "--seed", "4"], monkeypatch, capsys)
    assert code in (0, None), err
    head = out.splitlines()[0]
    if episodes == 1:
        assert " · 1 episode · " in head and " · seed 4 " in head and "episodes" not in head
    else:
        assert " · 2 episodes · " in head and " · seeds 4..5 " in head
