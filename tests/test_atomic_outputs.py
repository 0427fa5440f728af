"""Atomic outputs (issue 12 item 2; V28): a failed or interrupted write loses nothing.

Every file goes to a temporary file in its folder and is renamed into place; files that belong
together (:class:`~hpea_analysis.files.AtomicGroup`) are all new or all old. The CLI checks its
output folder before any work, and IO errors and Ctrl-C give one line and a non-zero exit.

Real failures, not mocks, where the operating system can give them: a file-size limit
(``RLIMIT_FSIZE``) in a subprocess; a read-only folder (``chmod 555``; when the tests run as
root, whose ``CAP_DAC_OVERRIDE`` ignores file modes, the subprocess drops that capability from
its bounding set before ``exec``, so the folder is read-only for it as for any user); a path
under a file; SIGINT to a running ``hpea simulate``. A full disk needs a small filesystem
(a mount this suite may not make); it fails the same ``write``/``fsync`` calls with ``ENOSPC``
as the size limit does with ``EFBIG``, which is simulated in-process.
"""

from __future__ import annotations

import ctypes
import errno
import os
import resource
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hpea_analysis import files as F
from hpea_analysis.files import AtomicGroup, OutputPathError, temp_files, write_json, write_text

ROOT = Path(__file__).resolve().parents[1]
OLD_RESULT = '{"previous": "result"}\n'
OLD_CSV = "previous,timeseries\n1,2\n"

#: prctl(2) option and capability numbers from <linux/prctl.h> and <linux/capability.h>.
PR_CAPBSET_DROP = 24
CAP_DAC_OVERRIDE = 1

SHORT_SCENARIO = '[[segment]]\ntype = "hold"\nduration_s = 0.5\n'   # 1,000 CSV rows, ~200 kB
#: Long enough that SIGINT arrives while the closed loop runs (minutes of plant time).
LONG_SCENARIO = ('[[segment]]\ntype = "sine"\namplitude_m = 0.01\nfrequency_hz = 0.5\n'
                 'duration_s = 300.0\n')


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}


def _hpea(args, cwd, preexec=None, timeout=900):
    return subprocess.run([sys.executable, "-m", "hpea_analysis.cli", *map(str, args)], capture_output=True,
                          text=True, env=_env(), cwd=cwd, timeout=timeout, preexec_fn=preexec)


def _one_error_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith("hpea: "), lines[0]
    return lines[0]


def _previous(folder: Path) -> tuple[Path, Path]:
    out, ts = folder / "result.json", folder / "ts.csv"
    out.write_text(OLD_RESULT, encoding="utf-8")
    ts.write_text(OLD_CSV, encoding="utf-8")
    return out, ts


def _intact(out: Path, ts: Path) -> None:
    assert out.read_text(encoding="utf-8") == OLD_RESULT
    assert ts.read_text(encoding="utf-8") == OLD_CSV
    assert temp_files(out.parent) == []


# ---------------------------------------------------------------------------- in-process

def test_write_replaces_atomically_with_a_plain_files_mode(tmp_path):
    path = tmp_path / "a.json"
    write_text(path, "old\n")
    write_json(path, {"new": 1})
    assert path.read_text(encoding="utf-8") == '{\n  "new": 1\n}\n'
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert temp_files(tmp_path) == []


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EFBIG])
def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch, err):
    # a full disk (ENOSPC) or a size limit (EFBIG) as the kernel reports it from fsync/write
    path = tmp_path / "a.json"
    write_text(path, "old\n")

    def full(fd):
        raise OSError(err, os.strerror(err))

    monkeypatch.setattr(F.os, "fsync", full)
    with pytest.raises(OSError) as info:
        write_json(path, {"new": 1})
    assert info.value.errno == err and info.value.filename == str(path)  # names the target
    assert path.read_text(encoding="utf-8") == "old\n"
    assert temp_files(tmp_path) == []


def test_group_interrupted_inside_changes_nothing(tmp_path):
    out, ts = _previous(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        with AtomicGroup() as g:
            g.write_json(out, {"new": 1})
            raise KeyboardInterrupt
    _intact(out, ts)


def test_group_failed_rename_rolls_back(tmp_path, monkeypatch):
    out, ts = _previous(tmp_path)
    new = tmp_path / "new.txt"
    real = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # third member's rename fails after two were renamed
            raise OSError(errno.EIO, os.strerror(errno.EIO), str(src))
        return real(src, dst)

    monkeypatch.setattr(F.os, "replace", flaky)
    with pytest.raises(OSError) as info:
        with AtomicGroup() as g:
            g.write_json(out, {"new": 1})
            g.write_text(new, "brand new\n")
            g.write_text(ts, "new,csv\n")
    assert info.value.filename == str(ts)
    monkeypatch.setattr(F.os, "replace", real)
    _intact(out, ts)
    assert not new.exists()  # a member that did not exist before is removed again


def test_group_refuses_a_path_named_twice(tmp_path):
    with pytest.raises(OutputPathError, match="named twice"):
        with AtomicGroup() as g:
            g.write_text(tmp_path / "x", "a")
            g.write_text(tmp_path / "." / "x", "b")
    assert list(tmp_path.iterdir()) == []


def test_output_checks_name_the_path(tmp_path):
    a_file = tmp_path / "f"
    a_file.write_text("x", encoding="utf-8")
    with pytest.raises(OutputPathError, match="is a folder"):
        F.check_output_file(tmp_path, "--out")
    with pytest.raises(OutputPathError, match="is not a folder"):
        F.check_output_file(a_file / "r.json", "--out")
    with pytest.raises(OutputPathError, match="is a file, expected a folder"):
        F.check_output_dir(a_file, "--out")
    with pytest.raises(OutputPathError, match="is a file"):
        F.check_output_dir(a_file / "sub" / "deeper", "--out")
    assert F.check_output_dir(tmp_path / "new" / "deeper", "--out") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # a check creates nothing
    assert temp_files(tmp_path) == []


# ---------------------------------------------------------------------------- subprocesses

def _limit_file_size(limit_bytes: int):
    def preexec():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of death by signal
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return preexec


def test_write_failing_half_way_keeps_result_and_timeseries(tmp_path):
    """V28: the timeseries CSV (~200 kB) exceeds a 64 kB file-size limit half-way; the result
    JSON (a few kB) was already staged: neither replaces its previous file, no temp file stays."""
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT_SCENARIO, encoding="utf-8")
    out, ts = _previous(tmp_path)
    proc = _hpea(["simulate", "--controller", "linear", "--scenario", scen, "--out", out, "--timeseries", ts],
                 tmp_path, preexec=_limit_file_size(64 * 1024))
    line = _one_error_line(proc)
    assert proc.returncode == 74, proc.stderr
    assert str(ts) in line and os.strerror(errno.EFBIG) in line
    _intact(out, ts)


def _without_dac_override():
    """As root: drop CAP_DAC_OVERRIDE from the bounding set, so after exec file modes bind."""
    if os.geteuid() != 0:
        return None

    def preexec():
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_CAPBSET_DROP, CAP_DAC_OVERRIDE, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP, CAP_DAC_OVERRIDE)")
    return preexec


READ_ONLY_COMMANDS = {
    "simulate": lambda ro: ["simulate", "--controller", "linear", "--out", ro / "r.json"],
    "report": lambda ro: ["report", "--quick", "--no-progress", "--out", ro],
    "audit": lambda ro: ["audit", "--out", ro],
    "bench": lambda ro: ["bench", "--samples", "1", "--peers", "none", "--controllers", "linear", "--no-plant",
                         "--out", ro / "bench.json"],
    "verify": lambda ro: ["verify", "--out", ro],
}


@pytest.mark.parametrize("command", sorted(READ_ONLY_COMMANDS))
def test_read_only_folder_is_refused_before_any_work(tmp_path, command):
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "keep.json").write_text(OLD_RESULT, encoding="utf-8")
    ro.chmod(0o555)
    try:
        proc = _hpea(READ_ONLY_COMMANDS[command](ro), tmp_path, preexec=_without_dac_override())
    finally:
        ro.chmod(0o755)
    line = _one_error_line(proc)  # one line: nothing ran before the check (no progress, no table)
    assert proc.returncode == 2, proc.stderr
    assert "not writable" in line and str(ro) in line
    assert proc.stdout == ""
    assert sorted(p.name for p in ro.iterdir()) == ["keep.json"]
    assert (ro / "keep.json").read_text(encoding="utf-8") == OLD_RESULT


@pytest.mark.parametrize("case", ["simulate_out_is_folder", "simulate_out_under_file", "report_out_is_file"])
def test_wrong_kind_of_output_path(tmp_path, case):
    a_file = tmp_path / "f.txt"
    a_file.write_text("keep\n", encoding="utf-8")
    args = {"simulate_out_is_folder": ["simulate", "--controller", "linear", "--out", tmp_path],
            "simulate_out_under_file": ["simulate", "--controller", "linear", "--out", a_file / "r.json"],
            "report_out_is_file": ["report", "--quick", "--no-progress", "--out", a_file]}[case]
    proc = _hpea(args, tmp_path)
    line = _one_error_line(proc)
    assert proc.returncode == 2
    assert {"simulate_out_is_folder": "is a folder", "simulate_out_under_file": "is not a folder",
            "report_out_is_file": "is a file, expected a folder"}[case] in line
    assert a_file.read_text(encoding="utf-8") == "keep\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def test_ctrl_c_exits_130_with_one_line_and_no_partial_file(tmp_path):
    scen = tmp_path / "long.toml"
    scen.write_text(LONG_SCENARIO, encoding="utf-8")
    out, ts = _previous(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "hpea_analysis.cli", "simulate", "--controller", "linear",
                             "--scenario", str(scen), "--out", str(out), "--timeseries", str(ts)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as a terminal
    try:
        # started: imports and set-up done (a few CPU seconds), the closed loop under way
        deadline = time.monotonic() + 600
        while proc.poll() is None and _cpu_seconds(proc.pid) < 8.0 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before SIGINT; lengthen LONG_SCENARIO"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr[-2000:]
    lines = stderr.strip().splitlines()
    assert lines == ["hpea: interrupted (no partial file written)"], stderr[-2000:]
    assert stdout == ""
    _intact(out, ts)
