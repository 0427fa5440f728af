"""Parameter set, TOML loading and validation (V21)."""

import math
import pickle
import subprocess
import sys

import pytest

from hpea_analysis.cli import main
from hpea_analysis.params import TABLE1, ParameterError, load_params, param_table, params_from_mapping


def test_table1_values_are_the_papers():
    # Table 1 of Rouzbeh & Bone (2020), SI units
    assert TABLE1.A_A == 4.909e-4 and TABLE1.A_B == 4.123e-4
    assert TABLE1.P_s == 404000.0 and TABLE1.P_atm == 101000.0
    assert TABLE1.m_L == 10.0 and TABLE1.N_p == 15 and TABLE1.kappa == 70.0
    assert TABLE1.R1_mpc1 == (1.0, 1.0, 1.0, 1.0, 1e-3)
    assert TABLE1.du_max_mpc2 == (30.0, 60.0)
    # Section 4: C_v_hat = 0.8 C_v
    assert TABLE1.C_v_hat == pytest.approx(0.8 * 44.4, rel=1e-15)


def test_every_field_has_unit_and_source():
    for row in param_table():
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
    f.write_text("m_L = 12.5\n[controller]\nQ_mpc2 = [2e6]\nN_p = 10\n")
    p = load_params(f)
    assert p.m_L == 12.5 and p.Q_mpc2 == (2e6,) and p.N_p == 10
    assert p.A_A == TABLE1.A_A


BAD = [
    ("m_L = 0", "m_L"),
    ("m_L = -1.0", "m_L"),
    ("A_A = 0.0", "A_A"),
    ("A_B = -4e-4", "A_B"),
    ("L_S = 0", "L_S"),
    ("L_DV = -0.01", "L_DV"),
    ("tau_v = 0", "tau_v"),
    ("K_pp = -5e-5", "K_pp"),
    ("kappa = 0", "kappa"),
    ("P_s = 101000", "P_s"),
    ("P_s = 90000", "P_s"),
    ("P_cr = 1.2", "P_cr"),
    ("P_cr = 0", "P_cr"),
    ("m_L = nan", "m_L"),
    ("C_v = inf", "C_v"),
    ("bogus_key = 1", "bogus_key"),
    ("m_L = 'ten'", "m_L"),
    ("m_L = true", "m_L"),
    ("N_p = 1.5", "N_p"),
    ("Q_mpc1 = [1e4]", "Q_mpc1"),
    ("R1_mpc2 = [0.1, nan]", "R1_mpc2"),
    ("integrator = 'rk45'", "integrator"),
    ("Ts_mpc = 0.0103", "Ts_mpc"),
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
        load_params(f)
    assert field in str(exc.value)


@pytest.mark.parametrize("line,field", BAD[:6] + BAD[13:17])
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
