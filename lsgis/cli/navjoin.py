"""``lsgis navjoin``: a navigation time series + image times -> a Table A1 navigation file."""

from __future__ import annotations

import click

from lsgis.errors import OptionError

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run


@click.command(short_help="Interpolate a navigation time series at the images' times (Table A1 out).")
@click.argument("navcsv", type=click.Path(dir_okay=False))
@click.option("--images", required=True, type=click.Path(),
              help="Folder of images (times from their names) or a list file: 'path [time]' per line.")
@click.option("--time-pattern", "time_format", default="%y%m%d_%H%M%S", show_default=True,
              help="strptime format of the time stamp in image names "
                   "(ESC.960723_014628 = 1996-07-23 01:46:28).")
@click.option("--time-regex",
              help="Regex finding the stamp in a name (its first group) [default: from --time-pattern].")
@click.option("--nav-time-format",
              help="strptime format of the series' time column [default: Unix seconds or ISO 8601].")
@click.option("--crs", default="auto", show_default=True,
              help="For lon/lat series: 'auto' (UTM zone of the median position) or a projected CRS (EPSG:32625).")
@click.option("--max-gap", default=5.0, show_default=True, type=float,
              help="Seconds; no interpolation across longer gaps in the series.")
@click.option("--degrees", is_flag=True, help="The series' heading/pitch/roll are degrees (default radians).")
@click.option("--column", "column_specs", multiple=True, metavar="QUANTITY=NAME",
              help="Header name for a quantity the aliases miss, e.g. altitude=dvl_range; repeatable.")
@click.option("--skip-bad-frames", is_flag=True,
              help="Images with no pose (outside the series, in a gap) are listed and left out instead of failing.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Navigation file to write.")
@json_option
@overwrite_option
@quiet_option
@progress_option
def navjoin(navcsv, images, time_format, time_regex, nav_time_format, crs, max_gap, degrees, column_specs,
            skip_bad_frames, output, as_json, overwrite, quiet, progress_mode):
    """Give every image in --images the pose of NAVCSV at its time, written in the seed's Table A1 layout.

    \b
    Examples:
      lsgis navjoin NAV.csv --images images/ --crs auto -o NAV.txt
      lsgis navjoin NAV.csv --images images/ --crs EPSG:32625 --max-gap 2 -o NAV.txt
    """
    from lsgis.io.navjoin import join_navigation  # lazy: lsgis --help loads no library

    def task(progress):
        columns = {}
        for spec in column_specs:
            quantity, sep, name = spec.partition("=")
            if not sep or not quantity.strip() or not name.strip():
                raise OptionError(f"--column: expected QUANTITY=NAME, got {spec!r}")
            columns[quantity.strip().lower()] = name.strip()
        return join_navigation(navcsv, images, output, crs=crs, max_gap=max_gap, degrees=degrees,
                               time_format=time_format, time_regex=time_regex, nav_time_format=nav_time_format,
                               columns=columns or None, skip_bad_frames=skip_bad_frames, progress=progress,
                               overwrite=overwrite)

    report(run(task, quiet, progress_mode, as_json), as_json, _human)


def _human(result):
    crs_text = f"EPSG:{result.crs.to_epsg()}" if result.crs is not None and result.crs.to_epsg() else (
        "the series' own x/y CRS" if result.crs is None else result.crs.to_string())
    click.echo(f"navigation: {result.navigation} ({result.frames} frames, x/y in {crs_text}"
               + (", projected from lon/lat" if result.projected_from_lonlat else "") + ")")
    if result.crs is not None:
        click.echo(f"next: lsgis cog {result.navigation} --crs {crs_text} --camera CAMERA.json -o mosaic.tif")
