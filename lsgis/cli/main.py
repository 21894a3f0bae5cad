"""The ``lsgis`` command line: thin commands over the library."""

import click

from .. import __version__
from .cog import cog
from .export import export
from .footprints import footprints
from .frames import frames
from .gmml import gmml
from .select import select
from .synth import synth
from .navjoin import navjoin
from .compare import compare
from .heading import heading
from .optimize import optimize
from .web import web


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="lsgis")
def cli():
    """lsgis: seafloor imaging surveys to GIS products (COG mosaics, GeoPackages)."""


cli.add_command(cog)
cli.add_command(footprints)
cli.add_command(frames)
cli.add_command(synth)
cli.add_command(navjoin)
cli.add_command(compare)
cli.add_command(gmml)
cli.add_command(select)
cli.add_command(export)
cli.add_command(heading)
cli.add_command(optimize)
cli.add_command(web)

if __name__ == "__main__":
    cli()
