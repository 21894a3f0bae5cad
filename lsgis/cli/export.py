"""``lsgis export``: part of a mosaic as GeoTIFF, PNG or JPEG with world file (the viewer's export)."""

from __future__ import annotations

import click

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run


@click.command(short_help="Export an area of a mosaic: GeoTIFF/PNG/JPEG + world file.")
@click.argument("mosaic", type=click.Path(dir_okay=False))
@click.option("--bbox", nargs=4, type=float, metavar="XMIN YMIN XMAX YMAX",
              help="Map box (mosaic CRS), snapped outward to the pixel grid.")
@click.option("--polygon", metavar="FILE[:LAYER]",
              help="Polygons (any vector format; reprojected): their box, pixels outside masked.")
@click.option("--window", nargs=4, type=int, metavar="COL ROW WIDTH HEIGHT", help="Mosaic pixels.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help=".tif (+ .tfw, .prj), .png (+ .pgw, .aux.xml) or .jpg (+ .jgw, .aux.xml).")
@click.option("--quality", default=90, show_default=True, type=int, help="JPEG quality.")
@json_option
@overwrite_option
@quiet_option
@progress_option
def export(mosaic, bbox, polygon, window, output, quality, as_json, overwrite, quiet, progress_mode):
    """Write an area of MOSAIC (a mosaic COG) with its georeferencing, for other GIS software.

    \b
    Examples:
      lsgis export mosaic.tif --bbox 564300 4127080 564320 4127100 -o area.png
      lsgis export mosaic.tif --bbox 564300 4127080 564320 4127100 -o area.tif --json
    """
    from lsgis.products.export import export_area  # lazy: lsgis --help loads no library

    result = run(lambda progress: export_area(mosaic, output, bbox=bbox or None, polygon=polygon,
                                              window=window or None, quality=quality, progress=progress,
                                              overwrite=overwrite),
                 quiet, progress_mode, as_json)
    report(result, as_json, _human)


def _human(result):
    col, row, w, h = result.window
    click.echo(f"export: {result.path} ({w} x {h} px from column {col}, row {row}; "
               f"{result.valid_pixels} valid) + {', '.join(p.name for p in result.sidecars)}")
