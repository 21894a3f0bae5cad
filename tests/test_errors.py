"""Library errors name the library's parameters; the CLI writes each as its own flag."""

import ast
import json
import re
from pathlib import Path

from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.cli.options import flag_spelling
from lsgis.errors import OptionError

PACKAGE = Path(__file__).resolve().parent.parent / "lsgis"
FLAG = re.compile(r"(?<![\w`-])--[a-z][a-z0-9-]*")


def _message_strings(node):
    """The string constants (f-string parts too) of a raise statement or a warnings.warn call."""
    for sub in ast.walk(node):
        if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
            yield sub.value


def _flags_in_messages(source):
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Raise) or (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "warn"):
            found += [(node.lineno, m) for s in _message_strings(node) for m in FLAG.findall(s)]
    return found


def test_library_messages_name_parameters_not_flags():
    """No error or warning raised under ``lsgis/`` (outside ``lsgis/cli``) spells a command-line flag."""
    found = [f"{path.relative_to(PACKAGE.parent)}:{line}: {flag}" for path in sorted(PACKAGE.rglob("*.py"))
             if "cli" not in path.relative_to(PACKAGE).parts
             for line, flag in _flags_in_messages(path.read_text(encoding="utf-8"))]
    assert not found, "\n".join(found)


def test_the_flag_check_sees_a_flag():
    """The scan above is not vacuous: a raise spelling ``--crs`` is found, a backticked parameter is not."""
    assert _flags_in_messages('raise OptionError(f"--crs: {x}")\n') == [(1, "--crs")]
    assert _flags_in_messages('raise OptionError("crs", f"give `crs` {x}")\n') == []


def test_an_option_error_reads_parameter_then_reason_and_keeps_them_when_pickled():
    import pickle

    err = OptionError("coverage_cell", "must be a positive number of metres, got -1")
    assert str(err) == "`coverage_cell`: must be a positive number of metres, got -1"
    assert err.spelled() == "coverage_cell: must be a positive number of metres, got -1"
    again = pickle.loads(pickle.dumps(err))
    assert (again.parameter, again.reason, str(again)) == (err.parameter, err.reason, str(err))
    assert OptionError("give `a` or `b`").parameter is None


def test_the_cli_spells_a_parameter_as_the_flag_that_sets_it():
    """``camera_path`` is ``--camera`` (a click parameter of that name), ``gpkg_path`` is ``--gpkg`` (the name
    without ``_path``), ``max_rounds`` is ``--rounds`` (the table), an unknown name stays as it is."""
    cog, optimize = cli.commands["cog"], cli.commands["optimize"]
    spell = flag_spelling(cog)
    assert [spell(n) for n in ("camera_path", "gpkg_path", "coverage_cell", "correction")] == \
        ["--camera", "--gpkg", "--coverage-cell", "correction"]
    assert flag_spelling(optimize)("max_rounds") == "--rounds"
    assert flag_spelling(optimize)("threads") == "--threads"


def test_a_bad_value_is_reported_with_the_commands_flag_and_the_parameter_in_json(small_survey, tmp_path):
    nav, cam = small_survey["navigation"], small_survey["camera"]
    args = ["footprints", str(nav), "--camera", str(cam), "--crs", "EPSG:32625", "-o", str(tmp_path / "f.gpkg"),
            "--coverage-cell", "-1"]
    out = tmp_path / "f.gpkg"
    human = CliRunner().invoke(cli, args)
    assert human.exit_code == 1
    assert "lsgis: error: --coverage-cell: must be a positive number of metres, got -1" in human.output
    assert "`" not in human.output
    machine = CliRunner().invoke(cli, [*args, "--json"])
    error = json.loads(machine.stdout.strip().splitlines()[-1])["error"]
    assert error["parameter"] == "coverage_cell" and error["message"].startswith("--coverage-cell: ")
    assert not out.exists()
