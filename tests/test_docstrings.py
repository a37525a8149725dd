"""Every public function, class and method of craniosim has a numpydoc docstring."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _checker():
    from scripts import load_script

    return load_script("check_docstrings")


def test_checker_finds_missing_sections(tmp_path):
    (tmp_path / "m.py").write_text(
        "def f(x):\n    return x\n\n"
        "class C:\n    def g(self, y):\n        '''Do.'''\n        return y\n"
        "    def _h(self, z):\n        return z\n"
    )
    out = _checker().check_file(tmp_path / "m.py", tmp_path)
    assert out == [
        "m.py:1 f: no docstring",
        "m.py:4 C: no docstring",
        "m.py:5 C.g: no Parameters section",
        "m.py:5 C.g: no Returns section",
    ]


def test_public_api_has_numpydoc_docstrings():
    offenders = _checker().check_package(ROOT / "src" / "craniosim")
    assert offenders == [], "\n".join(offenders)
