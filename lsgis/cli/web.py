"""``lsgis web``: a static web viewer of a mosaic and its GeoPackage (any web server or object store)."""

from __future__ import annotations

import click

from lsgis.errors import OptionError

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run


@click.command(short_help="A static web viewer: OpenLayers page + COG + footprints, shared by link.")
@click.argument("mosaic", required=False, type=click.Path(dir_okay=False))
@click.argument("gpkg", required=False, type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False),
              help="Site folder: new, empty, or an earlier lsgis web site (replaced).")
@click.option("--images", type=click.Path(file_okay=False),
              help="Folder the frames' image paths are relative to (the navigation's), for thumbnails "
                   "[default: the GeoPackage's folder].")
@click.option("--no-thumbnails", is_flag=True, help="No frame thumbnails in the site.")
@click.option("--title", help="Page title [default: the mosaic's file name].")
@click.option("--hide-footprints", is_flag=True, help="Footprints layer off when the page opens.")
@click.option("--serve", is_flag=True,
              help="Then serve the site on 127.0.0.1 (with Range requests) until Ctrl-C; "
                   "without MOSAIC GPKG, serve an existing site.")
@click.option("--port", default=8000, show_default=True, type=int, help="--serve: port (0: any free one).")
@json_option
@overwrite_option
@quiet_option
@progress_option
def web(mosaic, gpkg, output, images, no_thumbnails, title, hide_footprints, serve, port, as_json, overwrite, quiet,
        progress_mode):
    """Write a web viewer of MOSAIC (a COG) and GPKG (its footprints and track) into a folder.

    Copy the folder to any static web server or object store (docs/web.md): the page reads only
    the tiles of the COG it shows, by HTTP range requests. A click lists the frames that see the
    place, nearest nadir first, with their thumbnails.

    \b
    Examples:
      lsgis web mosaic.tif mosaic.gpkg -o site/
      lsgis web mosaic.tif mosaic.gpkg -o site/ --title "Lucky Strike 1996" --serve
    """
    from lsgis.products.web import serve as make_server  # lazy: lsgis --help loads no library
    from lsgis.products.web import write_site  # lazy: lsgis --help loads no library

    def task(progress):
        if (mosaic is None) != (gpkg is None) or (mosaic is None and not serve):
            raise OptionError("give MOSAIC and GPKG (or --serve alone to serve an existing site)")
        if mosaic is None:
            return None
        return write_site(mosaic, gpkg, output, images=images, thumbnails=not no_thumbnails, title=title,
                          show_footprints=not hide_footprints, progress=progress, overwrite=overwrite)

    result = run(task, quiet, progress_mode, as_json)
    if result is not None:
        report(result, as_json, _human)
    if serve:
        server = run(lambda progress: make_server(output, port=port), quiet, progress_mode, as_json)
        click.echo(f"serving {output}/ at {server.url} (Ctrl-C to stop)", err=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()


def _human(result):
    click.echo(f"site:   {result.site}/ ({result.bytes / 1e6:.1f} MB; open {result.index} through a web server)")
    click.echo(f"frames: {result.frames} footprints, {result.thumbnails} thumbnails"
               + (f" ({result.missing_images} images not found)" if result.missing_images else ""))
    click.echo(f"crs:    {result.crs}")
