"""Start-up: the package and the command line load no heavy library until a stage needs it.

These are properties of the import graph (checked in a fresh interpreter), not timings.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Libraries that take a noticeable part of a second to import; only the stages that use
#: them may load them.
HEAVY = ("numba", "llvmlite", "vtk", "vtkmodules", "pyvista", "SimpleITK", "skfem", "scipy", "matplotlib", "pydicom")


def _loaded_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; the heavy modules it left in sys.modules."""
    probe = (f"import sys, json\n{code}\n"
             f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_package_and_cli_loads_no_heavy_library():
    assert _loaded_after("import craniosim; import craniosim.cli") == []


def test_full_parser_loads_no_heavy_library():
    """Every command's options (and their defaults from craniosim.pipeline) without a heavy import."""
    assert _loaded_after("import craniosim.cli; craniosim.cli.build_parser()") == []


def test_help_and_usage_errors_load_no_heavy_library():
    code = ("from craniosim.cli import main\n"
            "for argv in (['--help'], ['build', '--help'], ['simulate']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n")
    assert _loaded_after(code) == []


def test_public_api_names_resolve_lazily():
    """``craniosim.X`` still gives every public name, and ``segment`` / ``simulate`` stay functions."""
    import craniosim
    import craniosim.segment  # noqa: F401 - importing the stage module must not rebind the name
    import craniosim.simulate  # noqa: F401

    for name in craniosim.__all__:
        assert getattr(craniosim, name) is not None, name
    assert callable(craniosim.segment) and craniosim.segment.__module__ == "craniosim.segment"
    assert callable(craniosim.simulate) and craniosim.simulate.__module__ == "craniosim.simulate"
    assert set(craniosim.__all__) <= set(dir(craniosim))
    with pytest.raises(AttributeError):
        craniosim.no_such_name  # noqa: B018


def test_bad_plan_is_refused_before_the_solver_loads(model_dir, tmp_path):
    """A plan that does not fit the model is an error before numba (the solver) is imported."""
    plan = tmp_path / "plan.yaml"
    plan.write_text("name: bad\nmoves:\n  - segment: nosuchbone\n    translate: {posterior: 4}\n")
    out = tmp_path / "out"
    code = ("from craniosim.cli import main\n"
            f"assert main(['simulate', {str(model_dir)!r}, '--plan', {str(plan)!r}, '--out', {str(out)!r}]) == 2\n")
    loaded = _loaded_after(code)
    assert "numba" not in loaded and "vtk" not in loaded and "pyvista" not in loaded, loaded
    assert not out.exists()


@pytest.mark.parametrize("what", ["missing CT", "bad option", "missing model", "unparseable plan", "unknown segment",
                                  "move beyond the sanity bound"])
def test_refused_inputs_load_no_heavy_library(what, model_dir, tmp_path):
    """Every refused input is found before VTK, SimpleITK, SciPy or numba load (and before the model is read)."""
    out = tmp_path / "out"
    plan = tmp_path / "plan.yaml"
    plan.write_text({"unparseable plan": "moves: [\n",
                     "unknown segment": "moves: [{segment: nosuchbone, translate: {posterior: 4}}]\n"}.get(what, ""))
    argv = {
        "missing CT": ["build", str(tmp_path / "no_such.nrrd"), "--out", str(out)],
        "bad option": ["build", "phantom", "--out", str(out), "--skin-faces", "-5"],
        "missing model": ["simulate", str(tmp_path / "no_model"), "--preset", "setback", "--out", str(out)],
        "unparseable plan": ["simulate", str(model_dir), "--plan", str(plan), "--out", str(out)],
        "unknown segment": ["simulate", str(model_dir), "--plan", str(plan), "--out", str(out)],
        "move beyond the sanity bound": ["simulate", str(model_dir), "--preset", "setback", "--amount", "80",
                                         "--out", str(out)],
    }[what]
    code = "from craniosim.cli import main\n" f"assert main({argv!r}) == 2\n"
    if what in ("unknown segment", "move beyond the sanity bound"):  # the plan alone says so: no model read
        code += "assert 'craniosim.tissue' not in sys.modules\n"
    assert _loaded_after(code) == [], what
    assert not out.exists()


def test_native_library_warnings_are_silenced_when_the_library_loads():
    """The command line turns off VTK's and ITK's own warnings at their first import, not up front."""
    code = ("import sys\n"
            "from craniosim.cli import _quiet_native_libraries\n"
            "_quiet_native_libraries('build')\n"
            "assert 'SimpleITK' not in sys.modules and 'vtkmodules' not in sys.modules\n"
            "import SimpleITK, vtkmodules.vtkIOXML\n"
            "from vtkmodules.vtkCommonCore import vtkObject\n"
            "print(SimpleITK.ProcessObject.GetGlobalWarningDisplay(), vtkObject.GetGlobalWarningDisplay())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "0"]
