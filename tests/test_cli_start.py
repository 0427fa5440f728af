"""The command line's start (issue "One story a reader gets in a minute", its CLI part).

Contracts, not timings (the speed goals live in the benchmarks): building the parser, ``--help``,
``--version`` and ``<command> --help`` import no numerical package and none of the subcommands'
modules; Ctrl-C at any moment after ``main`` starts, also inside the lazy import of a
subcommand's code, is one line and exit status 130, never a traceback; the two new subcommands
``limit`` and ``achievable`` are registered and dispatched lazily; ``hpea bench``'s options, kept
as plain data in the CLI, equal :func:`hpea_analysis.bench.command.add_arguments`'s.
"""

from __future__ import annotations

import argparse
import ast
import os
import signal
import subprocess
import sys
import textwrap
import types

import pytest

import hpea_analysis
from hpea_analysis import cli

#: Packages that take seconds to import on a busy 2-core machine (numba, scipy and
#: python-control about 4 s of CPU together, measured before this change).
HEAVY = ("numpy", "scipy", "numba", "control", "matplotlib", "distributed", "dask")
#: The package's own subpackages a subcommand runs; the parser needs none of them.
SUBCOMMAND_CODE = ("bench", "verification", "control", "sim", "report", "study", "model", "analysis")
#: What Ctrl-C prints (the message ``tests/test_atomic_outputs.py`` expects of a running
#: ``hpea simulate``).
INTERRUPTED = "hpea: interrupted (no partial file written)"

#: ``hpea bench``'s option defaults in :mod:`hpea_analysis.bench` (the values the CLI copies).
BENCH_SOURCES = {
    "V18_MIN_SAMPLES": ("hpea_analysis.bench.goals", "V18_MIN_SAMPLES"),
    "PEER_NAMES": ("hpea_analysis.bench.peers", "PEER_NAMES"),
    "CONTROLLERS": ("hpea_analysis.bench.names", "CONTROLLERS"),
    "HORIZONS": ("hpea_analysis.bench.horizon", "HORIZONS"),
    "GROWTH_DURATION_S": ("hpea_analysis.bench.horizon", "GROWTH_DURATION_S"),
    "GROWTH_ROUNDS": ("hpea_analysis.bench.horizon", "GROWTH_ROUNDS"),
    "ROUNDS": ("hpea_analysis.bench.study_throughput", "ROUNDS"),
}


def _python(code: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("CI", None)
    # SIGINT as a terminal gives it: a test worker may have inherited SIGINT ignored, which a
    # child keeps (Python installs its KeyboardInterrupt handler only over the default)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=env, timeout=timeout, preexec_fn=_default_sigint)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _loaded(proc) -> dict:
    assert proc.returncode == 0, proc.stderr[-2000:]
    return ast.literal_eval(proc.stdout.strip().splitlines()[-1])


def test_building_the_parser_imports_no_numerical_package():
    # the contract as the issue states it, in a fresh interpreter
    proc = _python("""
        import sys, hpea_analysis.cli as c
        c.build_parser()
        print(sorted(m for m in sys.modules if m.split('.')[0] in {'numpy','scipy','numba','control',
                                                                     'matplotlib','distributed','dask'}))
    """)
    assert _loaded(proc) == []


def test_help_of_every_command_imports_nothing_heavy():
    proc = _python(f"""
        import contextlib, io, sys
        import hpea_analysis.cli as c
        commands = sorted(c.COMMANDS)
        for argv in [["--help"], ["--version"]] + [[cmd, "--help"] for cmd in commands]:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                try:
                    c.main(argv)
                except SystemExit as exc:
                    assert exc.code == 0, (argv, exc.code)
                else:
                    raise AssertionError(argv)
        heavy = sorted(m for m in sys.modules if m.split('.')[0] in {set(HEAVY)!r})
        own = sorted(m for m in sys.modules
                     if m.split('.')[:1] == ['hpea_analysis'] and len(m.split('.')) > 1
                     and m.split('.')[1] in {set(SUBCOMMAND_CODE)!r})
        print({{"commands": commands, "heavy": heavy, "own": own}})
    """)
    loaded = _loaded(proc)
    assert loaded["heavy"] == [] and loaded["own"] == []
    assert {"limit", "achievable", "bench", "simulate", "scenarios", "params"} <= set(loaded["commands"])


def test_version_output():
    # the installed console script; the version is hpea_analysis.__version__ (pyproject's 0.1.0)
    hpea = os.path.join(os.path.dirname(sys.executable), "hpea")
    argv = [hpea] if os.path.exists(hpea) else [sys.executable, "-m", "hpea_analysis"]
    proc = subprocess.run([*argv, "--version"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == f"hpea {hpea_analysis.__version__}\n" == "hpea 0.1.0\n"
    assert proc.stderr == ""


#: (command, module whose import the SIGINT interrupts): ``hpea scenarios`` imports numpy and
#: nothing heavier; ``hpea simulate`` imports numba and scipy (measured with an audit hook).
INTERRUPT_CASES = [
    (["scenarios"], "numpy"),
    (["params"], "hpea_analysis.control.settings"),
    (["simulate", "--controller", "linear", "--out", "{tmp}/r.json"], "numba"),
    (["simulate", "--controller", "linear", "--out", "{tmp}/r.json"], "scipy"),
]


@pytest.mark.parametrize("own_process", [True, False], ids=["console", "in_process"])
@pytest.mark.parametrize("argv,module", INTERRUPT_CASES, ids=lambda v: v if isinstance(v, str) else v[0])
def test_ctrl_c_inside_a_lazy_import_is_one_line_and_130(tmp_path, argv, module, own_process):
    # Deterministic: an audit hook sends this process SIGINT when the import of `module` begins,
    # so KeyboardInterrupt is raised from inside the import system, as a Ctrl-C during the first
    # seconds of a command did (a traceback inside scipy's import before this change).
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    call = "main()" if own_process else f"main({argv!r})"
    proc = _python(f"""
        import os, signal, sys
        sys.argv = ["hpea", *{argv!r}]
        fired = []
        def hook(event, args):
            if event == "import" and args[0] == {module!r} and not fired:
                fired.append(1)
                os.kill(os.getpid(), signal.SIGINT)
        from hpea_analysis.cli import main
        sys.addaudithook(hook)
        rc = {call}
        print("fired" if fired else "not fired")
        sys.exit(rc)
    """)
    assert proc.stdout.strip().splitlines()[-1:] == ["fired"], proc.stdout + proc.stderr[-2000:]
    assert proc.returncode == cli.EXIT_INTERRUPTED == 130, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [INTERRUPTED]
    assert not (tmp_path / "r.json").exists()


def test_ctrl_c_while_parsing_is_one_line_and_130():
    proc = _python("""
        import sys
        from hpea_analysis import cli
        def interrupted(*a, **k):
            raise KeyboardInterrupt
        cli.build_parser = interrupted
        sys.argv = ["hpea", "--version"]
        sys.exit(cli.main())
    """)
    assert proc.returncode == 130 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [INTERRUPTED]


def test_limit_and_achievable_are_registered_with_their_options():
    ap = cli.build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    assert helps["limit"] == ("certified lower bound on the position RMSE any controller can reach "
                              "(convex relaxation, dual-certified)")
    assert helps["achievable"] == ("best tracking the nonlinear plant can reach with the future known "
                                   "(CasADi/IPOPT trajectory optimisation, replayed on the plant)")
    a = ap.parse_args(["limit", "--scenario", "s.toml", "--params", "p.toml", "--tightenings", "none",
                       "--out", "b.json"])
    # cli_limit takes a list of names, or None for its table of none, each and both
    assert (a.command, str(a.scenario), str(a.params), a.tightenings, str(a.out)) == \
        ("limit", "s.toml", "p.toml", [], "b.json")
    assert ap.parse_args(["limit", "--tightenings", "fp_rate, stroke"]).tightenings == ["fp_rate", "stroke"]
    a = ap.parse_args(["limit"])
    assert (a.scenario, a.params, a.tightenings, a.out) == (None, None, None, None)
    a = ap.parse_args(["achievable", "--scenario", "s.toml", "--params", "p.toml", "--control-dt", "0.01",
                       "--out", "a.json"])
    assert (a.command, str(a.scenario), str(a.params), a.control_dt, str(a.out)) == \
        ("achievable", "s.toml", "p.toml", 0.01, "a.json")
    a = ap.parse_args(["achievable"])
    assert (a.scenario, a.params, a.control_dt, a.out) == (None, None, None, None)


@pytest.mark.parametrize("command,module,function", [
    ("limit", "hpea_analysis.analysis.limits", "cli_limit"),
    ("achievable", "hpea_analysis.analysis.achievable", "cli_achievable"),
])
def test_new_commands_dispatch_to_their_module(monkeypatch, command, module, function):
    seen = []
    fake = types.ModuleType(module)
    setattr(fake, function, lambda args: seen.append(args) or 0)
    monkeypatch.setitem(sys.modules, module, fake)
    assert cli.main([command, "--out", "x.json"]) == 0
    assert [(a.command, str(a.out)) for a in seen] == [(command, "x.json")]


def test_unknown_tightening_is_one_line_and_exit_2(monkeypatch, capsys):
    seen = []
    fake = types.ModuleType("hpea_analysis.analysis.limits")
    fake.TIGHTENINGS = {"fp_rate": "...", "stroke": "..."}  # the names of the module's table
    fake.cli_limit = seen.append
    monkeypatch.setitem(sys.modules, "hpea_analysis.analysis.limits", fake)
    import hpea_analysis.analysis as analysis_package  # `from ... import limits` reads its attribute first

    monkeypatch.setattr(analysis_package, "limits", fake, raising=False)
    assert cli.main(["limit", "--tightenings", "stroke,walls"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "hpea: error: --tightenings: unknown 'walls'; expected some of fp_rate, stroke or 'none'"]
    assert seen == []
    assert cli.main(["limit", "--tightenings", "stroke"]) == 0 and seen[0].tightenings == ["stroke"]


@pytest.mark.parametrize("value", ["0", "-0.01", "nan", "inf"])
def test_control_dt_must_be_a_positive_period(monkeypatch, capsys, value):
    seen = []
    fake = types.ModuleType("hpea_analysis.analysis.achievable")
    fake.cli_achievable = seen.append
    monkeypatch.setitem(sys.modules, "hpea_analysis.analysis.achievable", fake)
    assert cli.main(["achievable", f"--control-dt={value}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hpea: error: --control-dt must be a finite period > 0 s")
    assert seen == []


def test_a_command_whose_module_is_missing_is_one_line(capsys):
    args = argparse.Namespace(command="limit")
    assert cli._dispatch("hpea_analysis._no_such_module:cli_limit", args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hpea: error: `hpea limit` needs hpea_analysis._no_such_module, which this "
                   "installation does not have"]


def _options(parser) -> list[tuple]:
    return [(tuple(a.option_strings), a.dest, type(a).__name__, a.default, a.type, a.choices, a.help,
             a.metavar, a.nargs, a.required) for a in parser._actions]


def test_bench_options_equal_the_benchmark_own():
    # the CLI keeps `hpea bench`'s options as plain data; the benchmark's add_arguments is the source
    import importlib

    from hpea_analysis.bench.command import add_arguments

    for name, (module, attr) in BENCH_SOURCES.items():
        assert cli._BENCH_DEFAULTS[name] == getattr(importlib.import_module(module), attr), name
    ours, theirs = argparse.ArgumentParser(prog="x"), argparse.ArgumentParser(prog="x")
    cli._bench_arguments(ours)
    add_arguments(theirs)
    assert _options(ours) == _options(theirs)
    bench = next(a for a in cli.build_parser()._actions
                 if isinstance(a, argparse._SubParsersAction)).choices["bench"]
    # the same options, then the probes (hpea bench PROBE, tests/test_bench_probes.py)
    assert _options(bench)[:-1] == _options(theirs)
    assert _options(bench)[-1][1:3] == ("probe", "_SubParsersAction")


@pytest.mark.parametrize("entry", ["hpea_start", "package"])
def test_ctrl_c_while_the_package_loads(entry):
    # SIGINT as the import of the package's params module begins (under `import hpea_analysis`,
    # before hpea_analysis.cli.main can catch anything). The console script's entry, hpea_start,
    # imports the package inside its try: one line, 130. The package's own entry, as pip's
    # script called it before, cannot: the KeyboardInterrupt escapes with a traceback.
    call = ("import hpea_start\nrc = hpea_start.main()" if entry == "hpea_start"
            else "from hpea_analysis.cli import main\nrc = main()")
    proc = _python(f"""
        import os, signal, sys
        sys.argv = ["hpea", "--version"]
        def hook(event, args):
            if event == "import" and args[0] == "hpea_analysis.params":
                os.kill(os.getpid(), signal.SIGINT)
        sys.addaudithook(hook)
""" + textwrap.indent(call, "        ") + """
        sys.exit(rc)
    """)
    if entry == "hpea_start":
        assert proc.returncode == 130 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert proc.stderr.strip().splitlines() == [INTERRUPTED]
    else:
        assert proc.returncode != 130 and "KeyboardInterrupt" in proc.stderr


def test_console_script_enters_through_hpea_start():
    import hpea_start
    from importlib import metadata

    (ep,) = [e for e in metadata.entry_points(group="console_scripts") if e.name == "hpea"]
    assert ep.value == "hpea_start:main"
    assert (hpea_start.INTERRUPTED, hpea_start.EXIT_INTERRUPTED) == (INTERRUPTED, cli.EXIT_INTERRUPTED)
