"""The controller registry: the built-ins, entry points, run-time registration, the CLI."""

from __future__ import annotations

import json
from importlib import metadata

import numpy as np
import pytest

from hpea_analysis.cli import main
from hpea_analysis.control import registry as REG
from hpea_analysis.control.base import Command, CommandSpace, ControllerStats
from hpea_analysis.control.linear_pd import LinearPD
from hpea_analysis.control.mpc import MPC
from hpea_analysis.params import TABLE1, ParameterError
from hpea_analysis.sim.loop import run
from hpea_analysis.sim.scenarios import load_scenario

SCEN = """name = "registry"
[[segment]]
type = "hold"
duration_s = 0.02
[[segment]]
type = "step"
to_m = 0.01
duration_s = 0.08
"""


class HoldForce:
    """A minimal user controller: asks for a constant desired force, no electric force."""

    name = "toy"
    Ts = 0.002
    horizon = 0

    def __init__(self, params, F_pd: float = 5.0):
        self.F_pd = F_pd
        self.command_space = CommandSpace.force(params)
        self.previous_input = np.zeros(2)

    def reset(self):
        pass

    def stats(self):
        return ControllerStats()

    def step(self, obs):
        return Command(u=np.array([self.F_pd, 0.0]), kind="force")


def make_toy(params=TABLE1, **settings):
    """The factory an entry point names."""
    return HoldForce(params, **settings)


@pytest.fixture
def toy_registered():
    REG.register("toy", make_toy)
    yield
    REG.unregister("toy")


def test_builtins_are_registered_in_order():
    assert REG.CONTROLLER_NAMES == ("mpc1", "mpc2", "mpc3", "linear")
    assert REG.registered_names()[:4] == REG.CONTROLLER_NAMES
    assert isinstance(REG.build("linear", TABLE1), LinearPD)
    m = REG.build("mpc2", TABLE1)
    assert isinstance(m, MPC) and m.command_space.has_rate_bounds
    assert not REG.build("mpc3", TABLE1).command_space.has_rate_bounds


def test_unknown_name_is_one_line_listing_the_registered_names():
    with pytest.raises(ParameterError) as exc:
        REG.build("pid", TABLE1)
    msg = str(exc.value)
    assert "\n" not in msg and "'pid'" in msg
    for n in REG.CONTROLLER_NAMES:
        assert n in msg


def test_entry_point_object_is_loaded_and_registered():
    ep = metadata.EntryPoint(name="toy_ep", value=f"{__name__}:make_toy", group=REG.ENTRY_POINT_GROUP)
    try:
        e = REG.load_entry_point(ep)
        assert e.factory is make_toy and "toy_ep" in REG.registered_names()
        c = REG.build("toy_ep", TABLE1, F_pd=7.0)
        assert isinstance(c, HoldForce) and c.F_pd == 7.0
    finally:
        REG.unregister("toy_ep")


def test_entry_points_of_the_group_are_read(monkeypatch):
    ep = metadata.EntryPoint(name="toy_group", value=f"{__name__}:make_toy", group=REG.ENTRY_POINT_GROUP)
    seen = {}

    def fake_entry_points(group):
        seen["group"] = group
        return [ep]

    monkeypatch.setattr(REG.metadata, "entry_points", fake_entry_points)
    try:
        assert REG.load_entry_points(force=True) == ("toy_group",)
        assert seen["group"] == "hpea_analysis.controllers"
        assert REG.entry("toy_group").source == f"entry point {__name__}:make_toy"
    finally:
        REG.unregister("toy_group")


def test_a_broken_entry_point_is_one_line():
    ep = metadata.EntryPoint(name="broken", value="no_such_module_xyz:f", group=REG.ENTRY_POINT_GROUP)
    with pytest.raises(ParameterError, match="broken.*cannot be loaded"):
        REG.load_entry_point(ep)


def test_register_refuses_duplicates_and_builtin_removal():
    with pytest.raises(ParameterError, match="already registered"):
        REG.register("linear", make_toy)
    with pytest.raises(ParameterError, match="built in"):
        REG.unregister("mpc1")


def test_cli_simulates_a_controller_registered_at_run_time(tmp_path, toy_registered, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(SCEN, encoding="utf-8")
    out = tmp_path / "r.json"
    assert main(["simulate", "--controller", "toy", "--scenario", str(scen), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["controller"] == "toy" and doc["n_ctrl_samples"] == 50
    assert doc["bound_violations"] == 0 and np.isfinite(doc["rmse_mm"])
    # the same run through the library
    r = run("toy", load_scenario(scen), TABLE1)
    assert r.kind == "force" and np.all(r.F_pd == 5.0)


def test_cli_unknown_controller_exits_2(tmp_path, capsys):
    rc = main(["simulate", "--controller", "pid", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "registered: mpc1, mpc2, mpc3, linear" in err
    assert not (tmp_path / "r.json").exists()
