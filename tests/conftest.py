"""Shared fixtures: small scenarios built in code, so tests never depend on data/."""

from __future__ import annotations

import glob

import pytest

from herdflow.scenario import scenario_from_dict


def make_scenario(**overrides):
    """A valid one-fence map; keyword overrides replace top-level keys."""
    data = {
        "version": 1,
        "name": "test-fence",
        "world": [50.0, 50.0],
        "obstacles": [{"name": "fence", "polygon": [[0.0, 20.0], [35.0, 20.0], [35.0, 21.5], [0.0, 21.5]]}],
        "start": {"center": [25.0, 8.0], "radius": 3.0},
        "goal": {"center": [10.0, 40.0], "radius": 5.0},
        "max_steps": 3000,
    }
    data.update(overrides)
    return scenario_from_dict(data)


@pytest.fixture
def fence_scenario():
    return make_scenario()


@pytest.fixture
def open_scenario():
    return make_scenario(
        name="open",
        obstacles=[],
        start={"center": [25.0, 25.0], "radius": 3.0},
        goal={"center": [42.0, 42.0], "radius": 5.0},
    )


def software_vulkan_present() -> bool:
    """Whether a Vulkan driver and loader are installed (the headless viewer's tests need them)."""
    icds = glob.glob("/usr/share/vulkan/icd.d/*.json") + glob.glob("/etc/vulkan/icd.d/*.json")
    libs = glob.glob("/usr/lib/*/libvulkan.so.1") + glob.glob("/usr/lib/libvulkan.so.1")
    return bool(icds) and bool(libs)


needs_vulkan = pytest.mark.skipif(
    not software_vulkan_present(), reason="no Vulkan driver (make viewer-deps: apt-get install mesa-vulkan-drivers)"
)


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_a_temporary_folder(tmp_path_factory):
    """Models that learn without a logger of their own write SB3's default one under
    $SB3_LOGDIR (else an SB3-<date> folder in /tmp): keep it inside pytest's tmp folder."""
    import os

    previous = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3-logs"))
    yield
    if previous is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = previous


def run_main(args: list[str], monkeypatch, capsys) -> tuple[int, str, str]:
    """``herdflow ARGS`` in this process: its exit code, stdout and stderr."""
    from stages import cli

    monkeypatch.setattr("sys.argv", ["herdflow", *args])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err
