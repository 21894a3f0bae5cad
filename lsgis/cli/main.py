"""The ``lsgis`` command line: thin commands over the library."""

import click

from lsgis import __version__

from .bathymetry import bathymetry
from .cog import cog
from .compare import compare
from .export import export
from .footprints import footprints
from .frames import frames
from .gmml import gmml
from .heading import heading
from .navjoin import navjoin
from .optimize import optimize
from .select import select
from .synth import synth
from .web import web


def _show_versions(ctx, _param, value):
    if not value or ctx.resilient_parsing:
        return
    from lsgis.versions import show_versions  # lazy: lsgis --help loads no library

    for name, v in show_versions().items():
        click.echo(f"{name}: {v}")
    ctx.exit()


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="lsgis")
@click.option("--show-versions", is_flag=True, is_eager=True, expose_value=False, callback=_show_versions,
              help="Print the versions of lsgis and of the libraries it runs on (GDAL twice: rasterio's and "
                   "pyogrio's), then exit.")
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
cli.add_command(bathymetry)

if __name__ == "__main__":
    cli()
