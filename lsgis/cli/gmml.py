"""``lsgis gmml``: a navigation file to a GMML mosaic blueprint (seed Appendix A2)."""

from __future__ import annotations

import click

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run, survey_options


@click.command(short_help="Write the survey's GMML file (mosaic blueprint, seed Appendix A2).")
@click.argument("navigation", type=click.Path(dir_okay=False))
@survey_options
@click.option("--pixel-size", type=float, help="Mosaic pixel size, m [default: median ground sampling distance].")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="GMML file to write.")
@json_option
@overwrite_option
@quiet_option
@progress_option
def gmml(navigation, camera_path, fov, resolution_at_1m, crs, degrees, depth_column, skip_bad_frames, pixel_size,
         output, as_json, overwrite, quiet, progress_mode):
    """Write the GMML file of NAVIGATION: grid, camera, and per frame its pose, homography and overlaps.

    `lsgis cog --gmml FILE` builds the same mosaic from it (see docs/gmml.md).

    \b
    Examples:
      lsgis gmml NAV.txt --camera CAMERA.json --crs EPSG:32625 -o survey.gmml
    """
    from lsgis.workflows import gmml_from_files  # lazy: lsgis --help loads no library

    result = run(lambda progress: gmml_from_files(
        navigation, output, crs, camera_path=camera_path, fov=fov or None, resolution_at_1m=resolution_at_1m,
        degrees=degrees, depth_column=depth_column, skip_bad_frames=skip_bad_frames, pixel_size=pixel_size,
        overwrite=overwrite), quiet, progress_mode, as_json)
    report(result, as_json, lambda r: click.echo(
        f"gmml: {output} ({len(r.survey)} nodes; mosaic {r.grid.width} x {r.grid.height} px, "
        f"{r.grid.pixel_size:.6g} m)"))
