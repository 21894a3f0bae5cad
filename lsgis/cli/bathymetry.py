"""``lsgis bathymetry``: a seafloor elevation grid (COG) from the vehicle's own soundings."""

from __future__ import annotations

import click

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run


@click.command(short_help="Seafloor elevation COG from the navigation's depth and altitude.")
@click.argument("navigation", type=click.Path(dir_okay=False))
@click.option("--crs", help="Projected CRS of the navigation's x, y (anything pyproj reads, e.g. EPSG:32625).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="The elevation COG (Float32, m, positive up, the sea surface at 0; nodata NaN).")
@click.option("--cell", default=0.5, show_default=True, type=float, help="Grid cell, m.")
@click.option("--camera", "camera_path", type=click.Path(dir_okay=False),
              help="Camera JSON file: each sounding lies where the camera's optical axis meets the seafloor "
                   "(lever arm and attitude applied); without it, under the navigation's x, y.")
@click.option("--degrees", is_flag=True, help="The navigation's angles are degrees (default radians).")
@click.option("--depth-column", type=int, metavar="N",
              help="The vehicle depth's column number (1-based; default: the header's 'Depth' word).")
@click.option("--max-distance", type=float, metavar="M",
              help="Cells farther than M metres from every sounding are nodata [3 median steps along the track, "
                   "or 0.75 of the spacing of neighbouring lines when they are within 2 altitudes].")
@click.option("--smooth", default=0.0, show_default=True, type=float, metavar="S",
              help="Gaussian smoothing over the valid cells, sigma S metres (0: none).")
@click.option("--method", type=click.Choice(["linear", "cubic", "nearest"]), default="linear", show_default=True,
              help="Interpolation between soundings: linear or cubic (Clough-Tocher) on their Delaunay "
                   "triangulation, or the nearest sounding.")
@json_option
@overwrite_option
@quiet_option
@progress_option
def bathymetry(navigation, crs, output, cell, camera_path, degrees, depth_column, max_distance, smooth, method,
               as_json, overwrite, quiet, progress_mode):
    """Grid the seafloor elevation, -(depth + altitude), of each NAVIGATION row into a COG.

    \b
    Examples:
      lsgis bathymetry NAV.txt --crs EPSG:32625 -o seafloor.tif
      lsgis bathymetry NAV.txt --crs EPSG:32625 --camera CAMERA.json --cell 0.25 --smooth 0.5 -o seafloor.tif
    """
    from lsgis.workflows import bathymetry_from_files  # lazy: lsgis --help loads no library

    result = run(lambda progress: bathymetry_from_files(
        navigation, output, crs, cell=cell, camera_path=camera_path, degrees=degrees, depth_column=depth_column,
        max_distance=max_distance, smooth=smooth, method=method, progress=progress, overwrite=overwrite),
        quiet, progress_mode, as_json)
    report(result, as_json, lambda r: click.echo(
        f"elevation: {output} ({r.summary.soundings} soundings, {r.summary.grid.width} x {r.summary.grid.height} "
        f"cells of {cell:g} m, {r.summary.minimum:.2f} to {r.summary.maximum:.2f} m, "
        f"{100 * r.summary.nodata_fraction:.1f}% nodata)"))
