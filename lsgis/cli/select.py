"""``lsgis select``: the frames overlapping the kept earlier ones at most F (seed section 3.1)."""

from __future__ import annotations

import click

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run, survey_options


@click.command(short_help="Subset of frames with at most F overlap with earlier kept frames.")
@click.argument("navigation", type=click.Path(dir_okay=False))
@survey_options
@click.option("--max-overlap", required=True, type=float, metavar="F",
              help="Largest fraction of a frame the kept earlier frames may cover (the seed: 0.05).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Navigation file of the kept frames (Table A1 layout, the input's angle unit).")
@json_option
@overwrite_option
@quiet_option
@progress_option
def select(navigation, camera_path, fov, resolution_at_1m, crs, degrees, depth_column, skip_bad_frames, max_overlap,
           output, as_json, overwrite, quiet, progress_mode):
    """Write the rows of NAVIGATION kept by the seed's overlap rule, in navigation order.

    Frame i is kept when area(footprint i ∩ kept earlier footprints) / area(footprint i) <= F.

    \b
    Examples:
      lsgis select NAV.txt --camera CAMERA.json --max-overlap 0.05 -o NAV_SUBSET.txt
    """
    from lsgis.workflows import select_from_files  # lazy: lsgis --help loads no library

    result = run(lambda progress: select_from_files(
        navigation, output, max_overlap, camera_path=camera_path, fov=fov or None,
        resolution_at_1m=resolution_at_1m, degrees=degrees, depth_column=depth_column, skip_bad_frames=skip_bad_frames,
        crs=crs, overwrite=overwrite),
        quiet, progress_mode, as_json)
    report(result, as_json, lambda r: click.echo(
        f"selected {len(r.kept)} of {len(r.survey)} frames (max overlap {max_overlap:g}) -> {output}"))
