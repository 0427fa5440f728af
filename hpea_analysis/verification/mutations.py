"""Invalid input files for V20 and V21: every single-field mutation of a valid parameter
file, scenario file and reference CSV, and the ways to feed one to the loaders or to
``hpea simulate`` (:func:`cli_rejects`).
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from hpea_analysis.control.config import load_config
from hpea_analysis.files import toml_value
from hpea_analysis.control.settings import MPC2Settings
from hpea_analysis.params import TABLE1, Params

__all__ = ["Mutation", "params_to_toml", "parameter_mutations", "settings_mutations",
           "scenario_mutations", "BASE_CSV",
           "reference_csv_mutations", "write_mutation", "load_mutation", "run_cli", "cli_rejects"]


@dataclass(frozen=True)
class Mutation:
    """One invalid variant of a valid input file.

    ``target`` is ``"params"``, ``"scenario"`` or ``"csv"``; ``name`` a short label; the error
    message must contain every string of ``needles`` (the field, and the value or the line);
    ``content`` is the whole file (text, or bytes for an encoding error); ``stage`` is where
    the error is detected: ``"load"`` (reading the file) or ``"run"`` (the stroke check of
    the sampled reference, still before any simulation).
    """

    target: str
    name: str
    needles: tuple
    content: Any
    stage: str = "load"




def params_to_toml(p: Params) -> str:
    """A complete parameter file: every field of ``p`` as ``name = value`` (SI units)."""
    lines = ["# every field of the parameter set (SI units)"]
    for f in fields(p):
        lines.append(f"{f.name} = {toml_value(getattr(p, f.name))}")
    return "\n".join(lines) + "\n"


def _rep(v) -> str:
    """How the validators print a value: TOML numbers of float fields arrive as floats."""
    return repr(v)


def _bad_values(kind: str, default) -> list[tuple[Any, str]]:
    """(bad value, its repr in the error message) for one scalar field kind."""
    from hpea_analysis.params import CHOICE, FINITE, FRACTION, NONNEG, POS, POSINT

    nan, inf = float("nan"), float("inf")
    common = [(nan, "nan"), (inf, "inf"), ("text", "'text'"), (True, "True")]
    if kind == POS:
        neg = -abs(float(default)) if default else -1.0
        return [(0.0, "0.0"), (neg, repr(neg)), (-inf, "-inf"), ([1, 2], "[1, 2]")] + common
    if kind == NONNEG:
        neg = -abs(float(default)) if default else -1.0
        return [(neg, repr(neg)), (-inf, "-inf")] + common
    if kind == FINITE:
        return [(-inf, "-inf")] + common
    if kind == FRACTION:
        return [(0.0, "0.0"), (1.0, "1.0"), (1.5, "1.5"), (-0.5, "-0.5")] + common
    if kind == POSINT:
        return [(0, "0"), (-3, "-3"), (1.5, "1.5"), (nan, "nan"), ("text", "'text'"), (True, "True")]
    if kind == CHOICE:
        return [("bogus", "'bogus'"), (1, "1"), (True, "True")]
    raise ValueError(kind)


def parameter_mutations(p: Params = TABLE1) -> list[Mutation]:
    """Every single-field mutation of the complete parameter file of ``p`` (V20, V21).

    Per field, by its validation kind: zero / negative / non-finite / wrong type / list for a
    number (positive fields), out-of-range (fractions, integers), unknown choice; per vector
    field: wrong length, a scalar, a NaN, a string or a negative element. Then the
    cross-field conditions (P_s <= P_atm, F_kf > F_sf, Delta-u signs, periods not multiples
    of the plant step), unknown and misspelled keys, a key given twice, broken TOML and a file
    that is not UTF-8; a valve lag tau_v below the integrator's stability limit; and every
    controller settings table's mutations (:func:`settings_mutations`).
    """
    from hpea_analysis.params import STABILITY_LIMIT

    base = params_to_toml(p)
    lines = base.splitlines()
    idx = {f.name: i for i, f in enumerate(fields(p), start=1)}
    out: list[Mutation] = []

    def with_line(name: str, rhs: str) -> str:
        new = list(lines)
        new[idx[name]] = f"{name} = {rhs}"
        return "\n".join(new) + "\n"

    for f in fields(p):
        for v, vals in _field_cases(f, getattr(p, f.name)):
            out.append(Mutation("params", f"{f.name} = {toml_value(v)}", (f.name,) + vals,
                                with_line(f.name, toml_value(v))))
    # cross-field conditions
    out.append(Mutation("params", "P_s = P_atm", ("P_s", repr(float(p.P_atm))),
                        with_line("P_s", repr(float(p.P_atm)))))
    below = 0.9 * p.P_atm
    out.append(Mutation("params", "P_s < P_atm", ("P_s", repr(below)), with_line("P_s", repr(below))))
    above = p.F_sf + 1.0
    out.append(Mutation("params", "F_kf > F_sf", ("F_kf", repr(above)), with_line("F_kf", repr(above))))
    s2 = MPC2Settings()
    du = [abs(s2.du_min[0])] + list(s2.du_min[1:])
    out.append(Mutation("params", "[mpc2] du_min > 0", ("du_min",),
                        base + f"\n[mpc2]\ndu_min = {toml_value([float(x) for x in du])}\n"))
    unstable = 0.5 * p.dt_plant / STABILITY_LIMIT[p.integrator]
    out.append(Mutation("params", "tau_v below the integrator's stability limit",
                        ("tau_v", repr(unstable), "unstable"), with_line("tau_v", repr(unstable))))
    out += settings_mutations(p, base)
    # keys and syntax
    out.append(Mutation("params", "unknown key", ("bogus_key", "unknown parameter"), base + "bogus_key = 1.0\n"))
    out.append(Mutation("params", "misspelled key", ("M_L", "m_L"), base.replace("\nm_L =", "\nM_L =", 1)))
    out.append(Mutation("params", "key given twice (table)", ("m_L", "given twice"),
                        base + f"[plant]\nm_L = {p.m_L!r}\n"))
    broken = list(lines)
    broken[idx["m_L"]] = "m_L = = 3"
    out.append(Mutation("params", "broken TOML", ("not valid TOML", f"line {idx['m_L'] + 1}"),
                        "\n".join(broken) + "\n"))
    out.append(Mutation("params", "not UTF-8", ("UTF-8",), base.encode("utf-8") + b"\n# \xff\xfe\n"))
    return out


def _field_cases(f, default) -> list[tuple[Any, tuple]]:
    """(bad value, strings the message must hold) for one field, by its validation kind (the
    same cases for a Params field and a settings field)."""
    from hpea_analysis.params import FINITE, NONNEG, POS

    m = f.metadata
    kind = m["kind"]
    if "length" not in m:
        return [(v, (rep,)) for v, rep in _bad_values(kind, default)]
    good = list(default)
    cases = [(good + [good[-1]], ()), (float(good[0]), (_rep(float(good[0])),)),
             ([float("nan")] + good[1:], ("nan",)), (["a"] + good[1:], ("'a'",))]
    if m["length"] > 1:
        cases.append((good[:-1], ()))
    if kind in (POS, NONNEG):
        cases.append(([-1.0] + good[1:], ("-1.0",)))
    if kind == FINITE:
        cases.append(([float("inf")] + good[1:], ("inf",)))
    return cases


def settings_mutations(p: Params = TABLE1, base: str | None = None) -> list[Mutation]:
    """Every single-field mutation of each controller's settings table (``[mpc1]``, ``[mpc2]``,
    ``[mpc3]``, ``[linear]``) appended to the complete parameter file of ``p`` (V21): the same
    cases by validation kind as :func:`parameter_mutations` gives a Params field; then per
    table a period that is not a whole multiple of the plant step and, for the controllers
    behind the inner PI loop, a period below ``Ts_pi``. The message names the table, the
    field and the value."""
    from hpea_analysis.control.settings import SETTINGS_CLASSES

    base = params_to_toml(p) if base is None else base
    out: list[Mutation] = []
    for table, cls in SETTINGS_CLASSES.items():
        defaults = cls()
        for f in fields(cls):
            for v, vals in _field_cases(f, getattr(defaults, f.name)):
                out.append(Mutation("params", f"[{table}] {f.name} = {toml_value(v)}",
                                    (f"[{table}]", f.name) + vals,
                                    base + f"\n[{table}]\n{f.name} = {toml_value(v)}\n"))
        bad_ts = defaults.Ts + 0.3 * p.dt_plant
        out.append(Mutation("params", f"[{table}] Ts not a multiple of dt_plant",
                            (f"[{table}]", "Ts", repr(bad_ts)), base + f"\n[{table}]\nTs = {bad_ts!r}\n"))
        if cls.uses_pi:
            below = p.Ts_pi - p.dt_plant
            out.append(Mutation("params", f"[{table}] Ts below Ts_pi",
                                (f"[{table}]", "Ts", repr(below), "Ts_pi"),
                                base + f"\n[{table}]\nTs = {below!r}\n"))
    return out


def _scenario_text(mapping: dict) -> str:
    lines = []
    for k, v in mapping.items():
        if k != "segment":
            lines.append(f"{k} = {toml_value(v)}")
    seg = mapping.get("segment")
    if isinstance(seg, list) and seg and all(isinstance(s, dict) for s in seg):
        for s in seg:
            lines += ["", "[[segment]]"] + [f"{k} = {toml_value(v)}" for k, v in s.items()]
    elif "segment" in mapping:
        lines.append(f"segment = {toml_value(seg)}")
    return "\n".join(lines) + "\n"


def scenario_mutations() -> list[Mutation]:
    """Every single-field mutation of the paper-like scenario file (V20, V21).

    Per segment and key: non-finite, string and boolean values, non-positive durations and
    frequencies, an unknown type, a non-string label, the key removed (required keys), an
    unknown key; top-level keys; no segments; a step beyond the stroke (detected when the
    reference is sampled, before any simulation).
    """
    from hpea_analysis.sim.scenarios import paper_scenario

    base = paper_scenario().to_mapping()
    out: list[Mutation] = []

    def mutated(fn) -> str:
        m = json.loads(json.dumps(base))
        fn(m)
        return _scenario_text(m)

    required = {"step": ("to_m", "duration_s"), "hold": ("duration_s",),
                "sine": ("amplitude_m", "frequency_hz", "duration_s")}
    seen_kinds = set()
    for i, seg in enumerate(base["segment"]):
        kind = seg["type"]
        if kind in seen_kinds:  # one segment of each type carries every mutation
            continue
        seen_kinds.add(kind)
        where = f"segment {i + 1}"
        for key in required[kind]:
            bad = [(float("nan"), "nan"), (float("inf"), "inf"), (float("-inf"), "-inf"),
                   ("text", "'text'"), (True, "True")]
            if key in ("duration_s", "frequency_hz"):
                bad += [(0.0, "0.0"), (-1.0, "-1.0")]
            for v, rep in bad:
                out.append(Mutation("scenario", f"{where} {key} = {toml_value(v)}", (where, key, rep),
                                    mutated(lambda m, i=i, key=key, v=v: m["segment"][i].__setitem__(key, v))))
            out.append(Mutation("scenario", f"{where} without {key}", (where, f"missing '{key}'"),
                                mutated(lambda m, i=i, key=key: m["segment"][i].pop(key))))
        out.append(Mutation("scenario", f"{where} unknown key", (where, "unknown key 'speed'"),
                            mutated(lambda m, i=i: m["segment"][i].__setitem__("speed", 1.0))))
        out.append(Mutation("scenario", f"{where} label = 5", (where, "label = 5"),
                            mutated(lambda m, i=i: m["segment"][i].__setitem__("label", 5))))
        for v, rep in (("ramp", "'ramp'"), (3, "3")):
            out.append(Mutation("scenario", f"{where} type = {v!r}", (where, "segment type", rep),
                                mutated(lambda m, i=i, v=v: m["segment"][i].__setitem__("type", v))))
        out.append(Mutation("scenario", f"{where} without type", (where, "missing 'type'"),
                            mutated(lambda m, i=i: m["segment"][i].pop("type"))))
    for v, rep in ((float("nan"), "nan"), (float("inf"), "inf"), ("zero", "'zero'"), (True, "True")):
        out.append(Mutation("scenario", f"start_m = {toml_value(v)}", ("start_m", rep),
                            mutated(lambda m, v=v: m.__setitem__("start_m", v))))
    out.append(Mutation("scenario", "name = 3", ("name = 3",), mutated(lambda m: m.__setitem__("name", 3))))
    out.append(Mutation("scenario", "unknown top-level key", ("unknown key 'colour'",),
                        mutated(lambda m: m.__setitem__("colour", "red"))))
    out.append(Mutation("scenario", "no segments", ("no [[segment]]",), mutated(lambda m: m.pop("segment"))))
    out.append(Mutation("scenario", "segment = []", ("segment", "non-empty"),
                        mutated(lambda m: m.__setitem__("segment", []))))
    out.append(Mutation("scenario", "segment = 'x'", ("segment", "non-empty"),
                        mutated(lambda m: m.__setitem__("segment", "x"))))
    step = next(i for i, s in enumerate(base["segment"]) if s["type"] == "step")
    out.append(Mutation("scenario", "step beyond the stroke", ("x_d = 0.2", "outside the stroke"),
                        mutated(lambda m: m["segment"][step].__setitem__("to_m", 0.2)), stage="run"))
    out.append(Mutation("scenario", "broken TOML", ("not valid TOML",),
                        _scenario_text(base).replace("[[segment]]", "[[segment]", 1)))
    out.append(Mutation("scenario", "not UTF-8", ("UTF-8",), _scenario_text(base).encode() + b"\n# \xff\n"))
    return out


#: The valid reference CSV the CSV mutations start from (a 20 mm ramp and back, 0.5 s).
BASE_CSV = ("t,x_d,v_d,a_d\n0,0,0,0\n0.1,0.004,0.04,0\n0.2,0.008,0.04,0\n0.3,0.012,0.04,0\n"
            "0.4,0.016,0.04,0\n0.5,0.02,0,0\n")


def reference_csv_mutations() -> list[Mutation]:
    """Every single-cell and structural mutation of :data:`BASE_CSV` (V20, V21).

    Each data cell replaced by ``nan``, ``inf``, ``-inf``, a word or nothing; a row with a cell
    missing or one too many; unknown, duplicate and missing columns; time not strictly
    increasing or not starting at 0; no data rows, one row, an empty file, a position beyond
    the stroke (detected when the reference is sampled, before any simulation), not UTF-8.
    """
    rows = [r.split(",") for r in BASE_CSV.strip().splitlines()]
    header, data = rows[0], rows[1:]
    out: list[Mutation] = []

    def text(h, d) -> str:
        return "\n".join(",".join(r) for r in [h] + d) + "\n"

    for r in range(len(data)):
        line = r + 2
        for c, col in enumerate(header):
            for bad, what in (("nan", "is not finite"), ("inf", "is not finite"),
                              ("-inf", "is not finite"), ("abc", "is not a number"), ("", "is not a number")):
                d = [list(x) for x in data]
                d[r][c] = bad
                out.append(Mutation("csv", f"line {line} {col} = {bad!r}",
                                    (f"line {line}", f"column {col!r}", repr(bad), what), text(header, d)))
    d = [list(x) for x in data]
    d[2] = d[2][:-1]
    out.append(Mutation("csv", "row with a cell missing", ("line 4", "3 values for 4 columns"), text(header, d)))
    d = [list(x) for x in data]
    d[2] = d[2] + ["0"]
    out.append(Mutation("csv", "row with a cell too many", ("line 4", "5 values for 4 columns"), text(header, d)))
    out.append(Mutation("csv", "unknown column", ("unknown column 'x'",),
                        text(["t", "x"] + header[2:], data)))
    out.append(Mutation("csv", "duplicate column", ("duplicate column",), text(header[:3] + ["x_d"], data)))
    out.append(Mutation("csv", "missing x_d", ("missing column 'x_d'",),
                        text([header[0]] + header[2:], [[r[0]] + r[2:] for r in data])))
    out.append(Mutation("csv", "missing t", ("missing column 't'",), text(header[1:], [r[1:] for r in data])))
    d = [list(x) for x in data]
    d[3][0] = d[2][0]
    out.append(Mutation("csv", "time repeated", ("line 5", "not strictly increasing"), text(header, d)))
    d = [list(x) for x in data]
    d[3][0], d[2][0] = d[2][0], d[3][0]
    out.append(Mutation("csv", "time decreasing", ("line 5", "not strictly increasing"), text(header, d)))
    d = [list(x) for x in data]
    d[0][0] = "0.05"
    out.append(Mutation("csv", "time not starting at 0", ("line 2", "must start at t = 0"), text(header, d)))
    out.append(Mutation("csv", "header only", ("no data rows",), text(header, [])))
    out.append(Mutation("csv", "one data row", ("at least two data rows",), text(header, data[:1])))
    out.append(Mutation("csv", "empty file", ("empty file",), ""))
    d = [list(x) for x in data]
    d[4][1] = "0.2"
    out.append(Mutation("csv", "position beyond the stroke", ("outside the stroke",), text(header, d),
                        stage="run"))
    out.append(Mutation("csv", "not UTF-8", ("UTF-8",), BASE_CSV.encode() + b"0.6,\xff,0,0\n"))
    return out


def write_mutation(m: Mutation, folder: Path) -> Path:
    """Write a mutation's file into ``folder``; returns its path."""
    suffix = ".csv" if m.target == "csv" else ".toml"
    path = Path(folder) / f"{m.target}{suffix}"
    if isinstance(m.content, bytes):
        path.write_bytes(m.content)
    else:
        path.write_text(m.content, encoding="utf-8")
    return path


def load_mutation(m: Mutation, path: Path, params: Params = TABLE1):
    """Load a mutated file the way the CLI does (file reader, then the stroke check)."""
    from hpea_analysis.sim.scenarios import load_reference_csv, load_scenario
    from hpea_analysis.sim.loop import SimOptions, run

    if m.target == "params":
        return load_config(path).params
    src = load_scenario(path) if m.target == "scenario" else load_reference_csv(path)
    # the closed loop checks the sampled reference against the stroke before it builds the
    # controller; one plant step is all that runs when the reference is valid
    run("linear", src, params, SimOptions(duration=params.dt_plant))
    return src


@functools.lru_cache(maxsize=1)
def installed_command():
    """The ``hpea`` command as installed: the ``console_scripts`` entry point named ``hpea``
    of this distribution (``pyproject.toml``), loaded by name, once per process (reading every
    distribution's entry points takes about 0.1 s).

    Verification sits below the command line in the package's layers (nothing here imports
    :mod:`hpea_analysis.cli`); V21 checks the command a user runs, so it finds that command the
    way the installer does, through its declared entry point, and drives it in this process
    (a subprocess per mutation would cost about 1 s each)."""
    from importlib.metadata import entry_points

    eps = [ep for ep in entry_points(group="console_scripts", name="hpea")
           if ep.dist is not None and ep.dist.metadata["Name"] == "hpea-analysis"]
    if not eps:
        raise RuntimeError("the `hpea` command is not installed (pip install -e .)")
    return eps[0].load()


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``hpea`` in this process: (exit status, stdout, stderr)."""
    main = installed_command()
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return int(rc), out.getvalue(), err.getvalue()


def cli_rejects(m: Mutation, folder: Path) -> tuple[bool, str]:
    """Feed a mutation to ``hpea simulate`` (params, scenario or reference) with output paths;
    True when the exit status is 2, stderr is one ``hpea: error:`` line with every needle, and
    no output file exists afterwards. Returns ``(ok, stderr)``."""
    folder = Path(folder)
    path = write_mutation(m, folder)
    res, ts = folder / "result.json", folder / "ts.csv"
    argv = ["simulate", "--controller", "linear", "--out", str(res), "--timeseries", str(ts)]
    if m.target == "params":
        argv += ["--params", str(path)]
    elif m.target == "scenario":
        argv += ["--scenario", str(path)]
    else:
        argv += ["--reference", str(path)]
    rc, _, err = run_cli(argv)
    lines = err.strip().splitlines()
    ok = (rc == 2 and len(lines) == 1 and lines[0].startswith("hpea: error:")
          and all(n in lines[0] for n in m.needles) and not res.exists() and not ts.exists()
          and "Traceback" not in err)
    return ok, err.strip()

