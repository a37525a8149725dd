"""The command line: entry points, build errors, exit status and no partial output."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from craniosim.cli import main


def test_python_dash_m_runs():
    out = subprocess.run([sys.executable, "-m", "craniosim", "--version"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("craniosim ")


def test_usage_error_is_one_line_with_status_2(capsys):
    assert_exit = pytest.raises(SystemExit)
    with assert_exit as exc:
        main(["simulate"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and len(err.splitlines()) == 1


@pytest.mark.parametrize("args, fragment", [
    (["--upper-centre", "0,-400,0"], "centre"),
    (["--lip-z", "400"], "lip"),
    (["--bone-hu", "5000"], "bone"),
])
def test_build_errors_exit_2_without_output(tmp_path, capsys, args, fragment):
    out = tmp_path / "model"
    assert main(["build", "phantom", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and fragment in err.lower() and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_build_writes_model_and_summary(tmp_path, capsys):
    out = tmp_path / "model"
    assert main(["build", "phantom", "--out", str(out), "--lip-z", "-62"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["landmarks"]["lip_z"] == -62.0
    assert summary["landmarks"]["source"]["lip_z"] == "user"
    assert summary["prisms_inverted"] == 0
    assert (out / "model.vtu").stat().st_size > 10000 and (out / "model.npz").is_file()
    assert "nodes" in capsys.readouterr().out


def test_missing_model_folder(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "nope"), "--preset", "setback", "--out", str(tmp_path / "o")]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
