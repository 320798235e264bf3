"""The numbers do not depend on the CPU's kernels: a perturbed-map generation, a rule cell and
a short training, each run through the ``herdflow`` command in a fresh process, give the same
bytes with the host's dispatch as forced to every library's x86-64 baseline, since herdflow
pins each library to one path (herdflow.cpu_paths). On a machine with AVX-512 this compares
AVX-512 with the baseline; on one without, AVX2 with the baseline. Without the pins
(``HERDFLOW_HOST_KERNELS=1``) the two trainings differ on this project's AVX2 machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_rl import _tiny_train_params

from herdflow.cpu_paths import HOST_KERNELS_VARIABLE, PINS, CpuPathsWarning, pin_cpu_paths, same_libm_as_x86_64_v3

ROOT = Path(__file__).parents[1]

# Every library's x86-64 baseline path forced from outside herdflow. (glibc's libm variants
# are the stated limit of herdflow.cpu_paths: forcing its non-FMA variant would change numbers.)
BASELINE = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    "OPENBLAS_CORETYPE": "Nehalem",
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
}
# numba's code generation too, which herdflow leaves alone: every kernel compiled again for a
# generic CPU (a minute more on a fresh clone's empty cache, so that run is marked slow).
GENERIC_NUMBA = {"NUMBA_CPU_NAME": "generic"}
# The variables a host run must not inherit from the test's own environment.
DISPATCH_VARIABLES = {*BASELINE, *GENERIC_NUMBA, *PINS, HOST_KERNELS_VARIABLE}

# A short training: learning from the 64th agent step, 480 agent steps of 80-step episodes
# (dozens of gradient steps through every layer: enough for any kernel's rounding to show).
TRAINING = dict(
    max_steps=400, budget_s=None, expert="none", learning_starts=64, timesteps=480, eval_every=240, eval_episodes=2
)


def params_file(folder: Path) -> Path:
    """The repository's params: two perturbed maps per gap variant, a four-episode perturbed
    rule cell of 7 sheep and 600 steps, and a short training."""
    params = _tiny_train_params(**TRAINING)
    params["scenarios"].update(lattice_goals=[], pachinko_goals=[], three_layer_gaps=[1, 3], perturbed_per_variant=2)
    params["eval"]["scale"] = "laptop"
    params["eval"]["perturbed"].update(values=[2], sheep=[7], episodes=4, max_steps=600)
    params["train"].update(seeds=[0], models={"perturbed": params["train"]["models"]["perturbed"]})
    path = folder / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def herdflow(env: dict, cwd: Path, *args: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "stages.cli", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]


def outputs(env: dict, folder: Path) -> dict[str, bytes]:
    """The maps, the rule cell's metrics (without its timings) and the trained weights of one
    pass through the three commands, in a fresh process each."""
    folder.mkdir()
    params = str(params_file(folder))
    fields = folder / "fields" / "three-layer-3gap"
    fields.mkdir(parents=True)
    (fields / "field.json").write_text(json.dumps({"alpha": 1.0, "beta": 0.5, "gamma": 0.0, "delta": 0.0}))
    herdflow(env, folder, "scenarios", "generate", "--params", params, "--out", "scenarios")
    herdflow(env, folder, "evaluate", "--params", params, "--out", "eval", "--group", "perturbed",
             "--method", "complex-rule", "--scenarios", "scenarios", "--fields", "fields")  # fmt: skip
    herdflow(env, folder, "train", "--params", params, "--scenarios", "scenarios", "--fields", "fields",
             "--out", "models", "--model", "perturbed", "--seed", "0", "--no-progress")  # fmt: skip
    found = {str(p.relative_to(folder)): p.read_bytes() for p in sorted((folder / "scenarios").glob("*.yaml"))}
    for path in sorted((folder / "eval").rglob("*.json")):
        document = json.loads(path.read_text())
        timings = ("worker_seconds", "cpu_seconds", "wall_s")
        found[str(path.relative_to(folder))] = json.dumps({k: v for k, v in document.items() if k not in timings})
    from herdflow.rl.dqn import HerdDQN

    policy = HerdDQN.load(folder / "models/perturbed/seed-0/model.zip", device="cpu").policy
    for name, tensor in policy.state_dict().items():
        found[f"weights:{name}"] = tensor.numpy().tobytes()
    return found


def fresh_env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in DISPATCH_VARIABLES}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def _same_bytes_on_the_host_and(forced: dict, folder: Path) -> None:
    host = outputs(fresh_env(), folder / "host")
    baseline = outputs(fresh_env(**forced), folder / "base")
    assert host.keys() == baseline.keys()
    assert any(k.startswith("scenarios/three-layer-3gap-p") for k in host) and any("eval" in k for k in host)
    differ = [k for k in host if host[k] != baseline[k]]
    assert not differ, f"these depend on the CPU's kernels: {differ}"


def test_maps_rule_cells_and_training_are_the_same_bytes_on_the_host_and_the_baseline_paths(tmp_path):
    _same_bytes_on_the_host_and(BASELINE, tmp_path)


@pytest.mark.slow  # every numba kernel compiled again for a generic CPU (pytest -m slow)
def test_the_same_bytes_with_numba_compiling_for_a_generic_cpu_too(tmp_path):
    _same_bytes_on_the_host_and({**BASELINE, **GENERIC_NUMBA}, tmp_path)  # numba caches generic code apart


def test_the_pins_reach_numpy_openblas_and_torch_in_a_process_that_imports_herdflow():
    if not same_libm_as_x86_64_v3():
        pytest.skip("the pinned paths are x86-64-v3's (AVX2 and FMA)")
    probe = (
        "import herdflow, ctypes, numpy, torch\n"
        "from numpy._core._multiarray_umath import __cpu_features__ as f\n"
        "lib = ctypes.CDLL([l.split()[-1] for l in open('/proc/self/maps') if 'openblas' in l][0])\n"
        "name = lib.scipy_openblas_get_corename64_\n"
        "name.restype = ctypes.c_char_p\n"
        "print(f['X86_V3'], f['X86_V4'], f['AVX512_ICL'], name().decode(), torch.backends.cpu.get_cpu_capability())\n"
    )
    env = fresh_env(**BASELINE)  # herdflow's pins win over what the environment asked for
    done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["True", "False", "False", "Haswell", "AVX2"]
    kept = "import herdflow, os; print(os.environ.get('ATEN_CPU_CAPABILITY'))"
    env = fresh_env(**{HOST_KERNELS_VARIABLE: "1"})
    done = subprocess.run([sys.executable, "-c", kept], env=env, capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["None"]  # the host's kernels kept: nothing pinned


def test_pinning_after_numpy_loaded_warns_and_still_sets_the_environment(monkeypatch):
    assert "numpy" in sys.modules and np is not None
    for name in PINS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delenv(HOST_KERNELS_VARIABLE, raising=False)
    with pytest.warns(CpuPathsWarning, match="numpy"):
        assert pin_cpu_paths() == PINS
    assert all(os.environ[k] == v for k, v in PINS.items())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert pin_cpu_paths() == PINS  # already pinned: nothing to warn about
    monkeypatch.setenv(HOST_KERNELS_VARIABLE, "1")
    assert pin_cpu_paths() == {}


def test_only_a_cpu_with_avx2_and_fma_counts_as_running_the_x86_64_v3_math_library(tmp_path, monkeypatch):
    monkeypatch.setattr("platform.machine", lambda: "x86_64")
    cpuinfo = tmp_path / "cpuinfo"
    for flags, expected in (("fpu sse2 avx avx2 fma bmi2", True), ("fpu sse2 avx fma", False), ("fpu sse2", False)):
        cpuinfo.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
        assert same_libm_as_x86_64_v3(str(cpuinfo)) is expected
    assert same_libm_as_x86_64_v3(str(tmp_path / "absent")) is False
    monkeypatch.setattr("platform.machine", lambda: "aarch64")
    cpuinfo.write_text("flags\t\t: avx2 fma\n")
    assert same_libm_as_x86_64_v3(str(cpuinfo)) is False
