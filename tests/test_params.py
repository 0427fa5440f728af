"""Parameter set, TOML loading and validation (V21)."""

import math
import pickle
import subprocess
import sys

import pytest

from hpea_analysis.cli import main
from hpea_analysis.control.config import load_config
from hpea_analysis.control.settings import LinearPDSettings, MPC1Settings, MPC2Settings, MPC3Settings, settings_table
from hpea_analysis.params import MOVED, TABLE1, ParameterError, load_params, param_table, params_from_mapping


def test_table1_values_are_the_papers():
    # Table 1 of Rouzbeh & Bone (2020), SI units
    assert TABLE1.A_A == 4.909e-4 and TABLE1.A_B == 4.123e-4
    assert TABLE1.P_s == 404000.0 and TABLE1.P_atm == 101000.0
    assert TABLE1.m_L == 10.0 and MPC2Settings().N_p == 15 and MPC3Settings().kappa == 70.0
    assert MPC1Settings().R1 == (1.0, 1.0, 1.0, 1.0, 1e-3)
    assert MPC2Settings().du_max == (30.0, 60.0)
    assert (LinearPDSettings().K_Pc, LinearPDSettings().K_Dm) == (2000.0, 50.0)
    # Table 2: 10 ms MPCs, 1 ms linear
    assert MPC1Settings().Ts == MPC3Settings().Ts == 0.01 and LinearPDSettings().Ts == 0.001
    # Section 4: C_v_hat = 0.8 C_v
    assert MPC2Settings().C_v_hat(TABLE1) == pytest.approx(0.8 * 44.4, rel=1e-15)


def test_every_field_has_unit_and_source():
    rows = param_table() + [r for c in (MPC1Settings, MPC2Settings, MPC3Settings, LinearPDSettings)
                            for r in settings_table(c())]
    for row in rows:
        assert row["unit"] and row["source"] in {"Table 1", "Table 2", "Section 4", "choice", "derived"}
        assert row["description"]


def test_params_pickle_and_are_frozen():
    p = pickle.loads(pickle.dumps(TABLE1))
    assert p == TABLE1
    with pytest.raises(AttributeError):
        TABLE1.m_L = 3.0  # type: ignore[misc]


def test_derived_force_bounds_by_hand():
    # (P_s - P_atm) A_A = 303000 * 4.909e-4 = 148.7427 N; -(303000 * 4.123e-4) = -124.9269 N
    assert TABLE1.F_p_max == pytest.approx(148.7427, rel=1e-12)
    assert TABLE1.F_p_min == pytest.approx(-124.9269, rel=1e-12)


def test_toml_override(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("m_L = 12.5\n[plant]\nC_v = 40\n[mpc2]\nQ = [2e6]\nN_p = 10\n[linear]\nK_Pc = 2500\n")
    cfg = load_config(f)
    p = cfg.params
    assert p.m_L == 12.5 and p.C_v == 40.0 and p.A_A == TABLE1.A_A
    assert cfg.settings["mpc2"] == MPC2Settings(Q=(2e6,), N_p=10)
    assert cfg.settings["linear"].K_Pc == 2500.0 and cfg.settings["mpc1"] == MPC1Settings()


BAD = [
    ("m_L = 0", "m_L"),
    ("m_L = -1.0", "m_L"),
    ("A_A = 0.0", "A_A"),
    ("A_B = -4e-4", "A_B"),
    ("L_S = 0", "L_S"),
    ("L_DV = -0.01", "L_DV"),
    ("tau_v = 0", "tau_v"),
    ("K_pp = -5e-5", "K_pp"),
    ("P_s = 101000", "P_s"),
    ("P_s = 90000", "P_s"),
    ("P_cr = 1.2", "P_cr"),
    ("P_cr = 0", "P_cr"),
    ("m_L = nan", "m_L"),
    ("C_v = inf", "C_v"),
    ("bogus_key = 1", "bogus_key"),
    ("m_L = 'ten'", "m_L"),
    ("m_L = true", "m_L"),
    ("[mpc1]\nN_p = 1.5", "[mpc1] N_p = 1.5"),
    ("[mpc1]\nQ = [1e4]", "[mpc1] Q = (10000.0,): expected a list of 2"),
    ("[mpc2]\nR1 = [0.1, nan]", "[mpc2] R1 = nan"),
    ("integrator = 'rk45'", "integrator"),
    ("[mpc3]\nTs = 0.0103", "[mpc3] Ts = 0.0103"),
    ("[mpc3]\nkappa = 0", "[mpc3] kappa = 0"),
    ("[mpc2]\ndu_min = [30.0, -60.0]", "[mpc2] du_min"),
    ("[linear]\nK_Pc = -1", "[linear] K_Pc = -1"),
    ("[linear]\nbogus = 1", "[linear] bogus: unknown setting"),
    ("Q_mpc1 = [1e4, 1e-3]", "Q_mpc1 moved: write it as Q in table [mpc1]"),
    ("N_p = 10", "N_p moved: write it as N_p in tables [mpc1], [mpc2], [mpc3]"),
    ("Ts_linear = 0.002", "Ts_linear moved: write it as Ts in table [linear]"),
    ("[controller]\nkappa = 60", "kappa moved: write it as kappa in table [mpc3]"),
    ("F_kf = 20", "F_kf"),
    ("m_L = [1, 2]", "m_L"),
    ("this is not toml", "TOML"),
]


@pytest.mark.parametrize("line,field", BAD)
def test_invalid_parameter_file_names_field(tmp_path, line, field):
    """V21: one bad field per case -> ParameterError naming the field and the value."""
    f = tmp_path / "bad.toml"
    f.write_text(line + "\n")
    with pytest.raises(ParameterError) as exc:
        load_config(f)
    assert field in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("line,field", BAD[:6] + BAD[12:16])
def test_cli_bad_params_exit_2_one_line(tmp_path, capsys, line, field):
    """V21 via the CLI: exit 2, one line naming the field, nothing written."""
    f = tmp_path / "bad.toml"
    f.write_text(line + "\n")
    out = tmp_path / "out"
    assert main(["report", "--params", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and err.startswith("hpea: error:")
    assert not out.exists()


def test_cli_subprocess_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("m_L = -3\n")
    r = subprocess.run([sys.executable, "-m", "hpea_analysis.cli", "report", "--params", str(f),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "m_L = -3.0" in r.stderr


def test_missing_file():
    with pytest.raises(ParameterError, match="cannot read"):
        load_params("/nonexistent/params.toml")


def test_mapping_value_message_has_value():
    with pytest.raises(ParameterError) as exc:
        params_from_mapping({"T": -5})
    assert "T = -5.0" in str(exc.value)
    assert math.isfinite(TABLE1.T)


def test_every_former_flat_name_is_redirected():
    """Each name moved out of Params fails with one line naming its table(s)."""
    for old, (tables, new) in MOVED.items():
        with pytest.raises(ParameterError) as exc:
            params_from_mapping({old: 1.0})
        msg = str(exc.value)
        assert msg.startswith(f"{old} moved: write it as {new} in") and all(f"[{t}]" in msg for t in tables)


@pytest.mark.parametrize("text,needle", [
    ("Q_mpc1 = [1.0, 2.0]\n", "Q_mpc1 moved: write it as Q in table [mpc1]"),
    ("[mpc2]\nN_p = 0\n", "[mpc2] N_p = 0"),
])
def test_cli_params_bad_settings_exit_2_one_line(tmp_path, capsys, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["params", "--params", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_cli_params_prints_plant_and_every_controller_table(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text("[mpc3]\nkappa = 60.0\n")
    assert main(["params", "--params", str(f)]) == 0
    out = capsys.readouterr().out
    for table in ("[mpc1]", "[mpc2]", "[mpc3]", "[linear]"):
        assert table in out
    assert "m_L " in out and "kappa              60.0" in out
