"""The engine setting: ``engine: local`` needs no Ray, a bad value is one line naming its key, and
an unreachable ``ray.address`` is one line and exit 2 within a few seconds (no cluster here)."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from conftest import run_main

from herdflow.engine import EngineError, EngineParams, RayParams, connect, engine_params_from
from herdflow.errors import ParamsError
from herdflow.params import read_params

REPO = Path(__file__).resolve().parents[1]


def test_the_shipped_params_run_on_this_machine():
    assert read_params(REPO / "params.yaml").engine == EngineParams("local", RayParams())


@pytest.mark.parametrize(
    ("raw", "key"),
    [
        ({"engine": "spark"}, "engine"),
        ({"ray": {"adress": "x:1"}}, "ray.adress"),
        ({"ray": {"max_retries": -1}}, "ray.max_retries"),
    ],
)
def test_a_bad_engine_value_names_its_key(raw, key):
    with pytest.raises(ParamsError) as caught:
        engine_params_from(raw, "p.yaml")
    assert str(caught.value).startswith(f"p.yaml: {key}: ")


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize("address", [f"127.0.0.1:{_closed_port()}", "192.0.2.1:6379", "no-port"])
def test_an_unreachable_address_is_refused_within_its_timeout(address):
    started = time.monotonic()
    with pytest.raises(EngineError) as caught, connect(RayParams(address=address, connect_timeout_s=1)):
        pytest.fail("connected")
    assert time.monotonic() - started < 3
    assert str(caught.value).startswith("ray.address: ") and address in str(caught.value)


def test_the_command_with_an_unreachable_address_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    pytest.importorskip("ray", reason="the ray extra")
    params = tmp_path / "params.yaml"
    params.write_text(f"extends: {REPO / 'params.yaml'}\nengine: ray\nray:\n  address: 127.0.0.1:{_closed_port()}\n")
    scenario = tmp_path / "open.yaml"
    from conftest import make_scenario

    from herdflow.scenario import save_scenario

    save_scenario(make_scenario(), scenario)
    out = tmp_path / "field"
    started = time.monotonic()
    code, _, err = run_main(
        ["field", "optimize", str(scenario), "--out", str(out), "--params", str(params)], monkeypatch, capsys
    )
    assert code == 2 and time.monotonic() - started < 5
    assert (
        err.startswith("error: ray.address: no Ray head node answers at 127.0.0.1:")
        and len(err.strip().splitlines()) == 1
    )
    assert not out.exists()
