"""``lsgis footprints``: the survey GeoPackage alone, no mosaic."""

from __future__ import annotations

import click

from .options import (
    coverage_tif_option,
    dem_options,
    dem_source,
    json_option,
    overwrite_option,
    progress_option,
    quiet_option,
    report,
    run,
    survey_options,
)


@click.command(short_help="Footprints, track and coverage of a survey (no mosaic).")
@click.argument("navigation", type=click.Path(dir_okay=False))
@survey_options
@dem_options
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="GeoPackage path.")
@click.option("--coverage-cell", default=0.1, show_default=True, type=float, help="Coverage raster cell, m.")
@coverage_tif_option
@json_option
@overwrite_option
@quiet_option
@progress_option
def footprints(navigation, camera_path, fov, resolution_at_1m, crs, degrees, depth_column, skip_bad_frames, dem_path,
               dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance, output,
               coverage_cell, no_coverage_tif, as_json, overwrite, quiet, progress_mode):
    """Write the footprints, track and coverage of NAVIGATION to a GeoPackage.

    \b
    Examples:
      lsgis footprints NAV.txt --camera CAMERA.json --crs EPSG:32625 -o survey.gpkg
      lsgis footprints NAV.txt --fov 45 31 --crs EPSG:32625 --coverage-cell 0.5 -o survey.gpkg
    """
    from lsgis.workflows import footprints_from_files  # lazy: lsgis --help loads no library

    result = run(lambda progress: footprints_from_files(
        navigation, output, crs, camera_path=camera_path, fov=fov or None, resolution_at_1m=resolution_at_1m,
        degrees=degrees, depth_column=depth_column, skip_bad_frames=skip_bad_frames, coverage_cell=coverage_cell,
        coverage_tif=not no_coverage_tif, progress=progress, overwrite=overwrite,
        dem=dem_source(dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance)),
        quiet, progress_mode, as_json)
    report(result, as_json, lambda r: click.echo(f"gpkg: {output} ({len(r.survey)} footprints; "
                                                 "layers footprints, track, coverage)"))
