"""The package's layers (docs/design.md): one-way imports, every module in a layer, imports at the top."""

import ast
import re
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
    names = {part.strip() for layer in _contract()["layers"] for part in re.split("[|:]", layer)}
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


#: A function body longer than this many lines (its docstring apart) says why in a ``# Long:`` comment.
MAX_FUNCTION_LINES = 80


def _long_functions(source):
    tree = ast.parse(source)
    lines = source.splitlines()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            documented = isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
            start = body[0].end_lineno + 1 if documented else body[0].lineno
            first = body[1].lineno if documented and len(body) > 1 else body[0].lineno
            if node.end_lineno - start + 1 > MAX_FUNCTION_LINES:
                # The comment sits between the signature (or docstring) and the first statement.
                yield node.name, node.lineno, any(line.strip().startswith("# Long:")
                                                  for line in lines[node.lineno - 1:first])


def test_long_functions_say_why():
    """Every function over 80 lines carries a ``# Long:`` comment at the top of its body saying why it is not
    split (the rest were split: the layout's review found six of 130-190 lines)."""
    silent = [f"{path.relative_to(ROOT)}:{line}: {name}" for path in sorted(PACKAGE.rglob("*.py"))
              for name, line, says in _long_functions(path.read_text(encoding="utf-8")) if not says]
    assert not silent, "\n".join(silent)


def test_the_long_function_check_counts_lines():
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES + 1))
    assert [(n, says) for n, _, says in _long_functions(f"def f():\n{body}\n")] == [("f", False)]
    assert [(n, says) for n, _, says in _long_functions(f"def f():\n    # Long: a reason\n{body}\n")] == [("f", True)]


def test_the_module_paths_the_readme_documented_still_work_for_a_release():
    """lsgis 0.1's README showed ``from lsgis.mosaic import mosaic_from_files`` and ``lsgis.navigation``,
    ``lsgis.camera``, ``lsgis.geometry``, ``lsgis.survey``, ``lsgis.gpkg``: each still gives the same object,
    with a DeprecationWarning naming the new place; ``ls lsgis/`` has no such file."""
    code = """
import warnings
warnings.simplefilter("error", DeprecationWarning)
import lsgis.workflows, lsgis.io.navigation, lsgis.io.camera, lsgis.core.geometry, lsgis.core.survey
import lsgis.products.gpkg
old = [("lsgis.mosaic", "mosaic_from_files", lsgis.workflows),
       ("lsgis.navigation", "read_navigation", lsgis.io.navigation),
       ("lsgis.camera", "read_camera", lsgis.io.camera), ("lsgis.geometry", "frame_homography", lsgis.core.geometry),
       ("lsgis.survey", "prepare_survey", lsgis.core.survey), ("lsgis.gpkg", "write_gpkg", lsgis.products.gpkg)]
for module, name, new in old:
    try:
        exec(f"from {module} import {name}")
    except DeprecationWarning as w:
        assert new.__name__ + "." + name in str(w), w
    else:
        raise AssertionError(module + " did not warn")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ns = {}
        exec(f"from {module} import {name} as got", ns)
        assert ns["got"] is getattr(new, name), name
print("ok")
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr[-2000:]
    assert not [p for p in ("navigation.py", "camera.py", "geometry.py", "survey.py", "gpkg.py", "mosaic.py")
                if (PACKAGE / p).exists()]
