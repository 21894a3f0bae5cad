"""Helpers shared by the reliability suites (corpus, faults, properties, fuzzing).

A tiny survey is rendered once per session (:func:`tiny_template`, a fixture
in ``conftest.py``) with its mosaic, GeoPackage and GMML file; every test
works on its own copy (:class:`Workspace`), so it may damage it freely, and
checks that a failed run left its inputs byte-identical and its output folder
empty.
"""

from __future__ import annotations

import hashlib
import shlex
import shutil
import subprocess
import sys
import tempfile
from functools import cache
from pathlib import Path

from click.testing import CliRunner

from lsgis.cli.main import cli
from lsgis.testing.synth import SynthOptions, make_survey

#: 12 frames of 64 x 48 px: every command runs in a fraction of a second.
TINY = SynthOptions(frames=12, width=64, height=48, altitude=3.0, spacing=0.8, line_spacing=1.2, truth=False)
CRS = "EPSG:32625"
LSGIS = [sys.executable, "-m", "lsgis.cli.main"]


def build_template(folder: Path) -> Path:
    """The tiny survey plus ``mosaic.tif``, ``mosaic.gpkg`` and ``survey.gmml`` made from it."""
    s = make_survey(folder, TINY)
    nav, cam = str(s["navigation"]), str(s["camera"])
    for args in (["cog", nav, "--camera", cam, "--crs", CRS, "-o", str(folder / "mosaic.tif")],
                 ["gmml", nav, "--camera", cam, "--crs", CRS, "-o", str(folder / "survey.gmml")]):
        result = CliRunner().invoke(cli, args + ["-q"])
        assert result.exit_code == 0, result.output
    return folder


def snapshot(folder: Path) -> dict:
    """``{relative path: sha256}`` of every file under ``folder`` (hidden ones included).

    Files over 64 MiB (the sparse ones a test makes) count by size and modification time.
    """
    folder = Path(folder)
    if not folder.exists():
        return {}
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            st = p.stat()
            out[str(p.relative_to(folder))] = ((st.st_size, st.st_mtime_ns) if st.st_size > 1 << 26 else
                                               hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def leftovers(folder: Path) -> list:
    """Everything under ``folder``, hidden files included (a clean failure leaves nothing)."""
    folder = Path(folder)
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


class Workspace:
    """A private copy of the template survey (``inp``) and an empty output folder (``out``)."""

    def __init__(self, template: Path, tmp_path: Path):
        self.inp = tmp_path / "in"
        shutil.copytree(template, self.inp)
        self.out = tmp_path / "out"
        self.nav = self.inp / "navigation.txt"
        self.camera = self.inp / "camera.json"
        self.mosaic = self.inp / "mosaic.tif"
        self.gpkg = self.inp / "mosaic.gpkg"
        self.gmml = self.inp / "survey.gmml"

    # -- damaging the inputs --------------------------------------------------

    def image(self, i: int) -> Path:
        return self.inp / "images" / f"frame_{i:05d}.png"

    def rows(self) -> list:
        """The navigation's data rows as token lists (the header is line 1, row k is line k + 2)."""
        return [line.split() for line in self.nav.read_text().splitlines()[1:]]

    def write_rows(self, rows, path=None) -> Path:
        header = self.nav.read_text().splitlines()[0]
        path = path or self.nav
        path.write_text("\n".join([header] + [" ".join(r) for r in rows]) + "\n")
        return path

    def set_nav(self, row: int, column: int, value: str) -> Path:
        """Navigation row ``row`` (0-based; file line ``row + 2``) with token ``column`` replaced."""
        rows = self.rows()
        rows[row][column] = value
        return self.write_rows(rows)

    def write(self, name: str, content) -> Path:
        """A file in the input folder, from text or bytes."""
        path = self.inp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
        return path

    # -- command lines ----------------------------------------------------------

    def survey(self, command, *extra, nav=None, camera=None, output="m.tif", crs=CRS) -> list:
        """``command NAV --camera CAM --crs CRS -o out/OUTPUT -q`` for the survey commands."""
        args = [command, str(nav or self.nav)]
        if camera is not False:
            args += ["--camera", str(camera or self.camera)]
        if crs is not None:
            args += ["--crs", crs]
        return args + ["-o", str(self.out / output if isinstance(output, str) else output), "-q", *extra]

    def cog(self, *extra, **kw) -> list:
        return self.survey("cog", *extra, **kw)

    def footprints(self, *extra, **kw) -> list:
        return self.survey("footprints", *extra, output=kw.pop("output", "f.gpkg"), **kw)

    def select(self, *extra, max_overlap="0.05", **kw) -> list:
        kw.setdefault("crs", None)
        return self.survey("select", "--max-overlap", max_overlap, *extra, output=kw.pop("output", "sel.txt"),
                           **kw)

    def gmml_cmd(self, *extra, **kw) -> list:
        return self.survey("gmml", *extra, output=kw.pop("output", "s.gmml"), **kw)

    def optimize(self, *extra, **kw) -> list:
        return self.survey("optimize", *extra, output=kw.pop("output", "opt.txt"), **kw)

    def heading(self, *extra, **kw) -> list:
        kw.setdefault("crs", None)
        return self.survey("heading", *extra, output=kw.pop("output", "head.txt"), **kw)

    def cog_gmml(self, *extra, gmml=None, output="m.tif") -> list:
        return ["cog", "--gmml", str(gmml or self.gmml), "-o", str(self.out / output), "-q", *extra]

    def frames(self, *extra, gpkg=None) -> list:
        return ["frames", str(gpkg or self.gpkg), *extra, "-q"]

    def export(self, *extra, mosaic=None, output="a.tif") -> list:
        out = output if not isinstance(output, str) else self.out / output
        return ["export", str(mosaic or self.mosaic), *extra, "-o", str(out), "-q"]

    def compare(self, *extra, a=None, b=None, output="d.tif") -> list:
        out = output if not isinstance(output, str) else self.out / output
        return ["compare", str(a or self.mosaic), str(b or self.mosaic), "-o", str(out), "-q", *extra]


def invoke(args):
    """Run the CLI in this process; returns click's result (stdout and stderr apart)."""
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_clean_failure(result, c_stderr: str, words, exit_code=1):
    """Exit code, one line naming ``words``, no traceback, nothing printed by C libraries."""
    text = result.stdout + result.stderr
    assert "Traceback" not in text, text
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert result.exit_code == exit_code, text
    lines = result.stderr.strip().splitlines()
    if exit_code == 1:
        assert len(lines) == 1 and lines[0].startswith("lsgis: error: "), text
        message = lines[0]
    else:  # click's usage errors: usage, hint, then one "Error:" line
        errors = [line for line in lines if line.startswith("Error: ")]
        assert len(errors) == 1, text
        message = errors[0]
    for w in words:
        assert w in message, (w, message)
    assert result.stdout == "", text
    assert c_stderr == "", c_stderr  # OpenCV, libjpeg, GDAL writing past lsgis's message


def run_lsgis(args, **kw) -> subprocess.CompletedProcess:
    """The CLI in a child process (for signals, concurrency and mounts)."""
    return subprocess.run(LSGIS + [str(a) for a in args], capture_output=True, text=True, **kw)


@cache
def can_unshare() -> bool:
    """Whether this machine lets an unprivileged user mount a tmpfs in a namespace of its own."""
    if not shutil.which("unshare"):
        return False
    with tempfile.TemporaryDirectory() as d:
        probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {shlex.quote(d)}"],
                               capture_output=True)
    return probe.returncode == 0


def in_namespace(setup: str, args, after: str = "") -> subprocess.CompletedProcess:
    """``lsgis args`` after shell ``setup`` (mounts), in a private user and mount namespace.

    ``after`` runs next in the same namespace (its mounts vanish with it), its
    output after a ``@@`` line; the exit code is lsgis's.
    """
    command = " ".join(shlex.quote(a) for a in LSGIS + [str(a) for a in args])
    script = f"{setup} && {{ {command}; rc=$?; echo @@; {after or 'true'}; exit $rc; }}"
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True)
