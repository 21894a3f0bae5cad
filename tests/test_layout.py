"""The package's layers (docs/design.md): one-way imports, every module in a layer, imports at the top."""

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "lsgis"


def _contract():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]
    return next(c for c in config["contracts"] if c["type"] == "layers")


def test_import_linter_finds_every_contract_kept():
    """``lint-imports`` (import-linter, configured in pyproject.toml) exits 0: no module imports a higher layer,
    and only the CLI imports click (none imports QGIS)."""
    linter = Path(sys.executable).with_name("lint-imports")
    if not linter.exists():
        pytest.fail(f"{linter} is missing: the test extra installs import-linter")
    run = subprocess.run([str(linter), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "0 broken" in run.stdout


def test_every_module_is_in_a_layer():
    """A module outside the contract's layers would be checked by nothing: each entry of ``lsgis/`` is in one."""
    names = {part.strip() for layer in _contract()["layers"] for part in layer.split("|")}
    entries = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    entries |= {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert entries == names, (f"not in a layer: {sorted(entries - names)}; "
                              f"layers naming nothing: {sorted(names - entries)}")


def _nested_imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    yield sub


def test_imports_inside_functions_say_why():
    """Imports sit at the top of a module; the few inside a function (an optional dependency, the CLI's
    library loaded only when a command runs) carry a comment on their line saying why."""
    silent = []
    for path in sorted(PACKAGE.rglob("*.py")):
        source = path.read_text(encoding="utf-8")
        lines = source.splitlines()
        for node in _nested_imports(ast.parse(source)):
            if "#" not in lines[node.lineno - 1]:
                silent.append(f"{path.relative_to(ROOT)}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    assert not silent, "\n".join(silent)


def test_the_nested_import_check_sees_a_silent_one():
    """The check above fails on a function-body import without a comment (it is not vacuous)."""
    tree = ast.parse("def f():\n    import json\n    return json\n")
    assert [n.lineno for n in _nested_imports(tree)] == [2]


def test_the_public_api_names_load_from_the_modules_that_define_them():
    """Every name of ``lsgis.__all__`` loads, and is the object its module defines (not a copy)."""
    import importlib

    import lsgis

    for name in lsgis.__all__:
        if name == "__version__":
            continue
        module = importlib.import_module(lsgis._API[name])
        assert getattr(lsgis, name) is getattr(module, name), name
    with pytest.raises(AttributeError, match="no attribute .mosaic_frames."):
        lsgis.mosaic_frames  # noqa: B018  (a misspelt name is an AttributeError)
    assert "mosaic_from_files" in dir(lsgis)


def test_import_lsgis_alone_loads_no_gdal_or_opencv():
    """``import lsgis`` (and the error classes) in a fresh interpreter loads neither rasterio nor cv2."""
    code = ("import sys, lsgis; from lsgis import LsgisError; "
            "print(sorted(m for m in ('rasterio', 'cv2', 'shapely') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"
