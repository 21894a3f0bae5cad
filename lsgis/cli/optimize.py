"""``lsgis optimize``: register overlapping frames and globally align the navigation."""

from __future__ import annotations

import click

from .options import (
    chosen_threads,
    dem_options,
    dem_source,
    overwrite_option,
    progress_option,
    quiet_option,
    report,
    run,
    survey_options,
    threads_option,
)


@click.command(short_help="Globally aligned navigation from frame registration (seed section 3.2).")
@click.argument("navigation", type=click.Path(dir_okay=False))
@survey_options
@dem_options
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Optimised navigation file (same layout, rows and angle unit as NAVIGATION).")
@click.option("--fixes", "fixes_path", type=click.Path(dir_okay=False),
              help="Absolute positions of some frames: rows 'image x y sigma_m'.")
@click.option("--fiducials", "fiducials_path", type=click.Path(dir_okay=False),
              help="Landmarks: rows 'landmark NAME x y sigma_m' and 'seen NAME image u v'.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False),
              help="GeoPackage with layers links, fixes, fiducials and the optimised footprints.")
@click.option("--nav-sigma", default=2.0, show_default=True, type=float, help="Navigation x/y sigma, m.")
@click.option("--heading-sigma", default=5.0, show_default=True, type=float, help="Heading sigma, degrees.")
@click.option("--no-heading-prior", is_flag=True, help="Do not trust the compass at all (its sigma is infinite).")
@click.option("--attitude-sigma", default=0.5, show_default=True, type=float, help="Pitch/roll sigma, degrees.")
@click.option("--altitude-sigma", default=0.05, show_default=True, type=float,
              help="Altitude sigma (with --dem: the vehicle's elevation's), m.")
@click.option("--motion-sigma", default=0.1, show_default=True, type=float,
              help="Sigma of the navigation's position step between consecutive frames, m (dead reckoning).")
@click.option("--motion-heading-sigma", type=float,
              help="Sigma of its heading step, degrees [not used: a compass's steps are no better than it].")
@click.option("--no-motion", is_flag=True, help="No relative-motion constraints between consecutive frames.")
@click.option("--slope-sigma", default=0.1, show_default=True, type=float,
              help="Each frame's seafloor is a plane of its own: sigma of its slope (rise per metre).")
@click.option("--flat-seafloor", is_flag=True,
              help="A level seafloor under every frame (no slopes solved for). With --dem neither applies: the "
                   "matched pixels' rays are cast onto the terrain.")
@click.option("--detector", default="sift", show_default=True, type=click.Choice(["sift", "orb", "akaze"]),
              help="Features for registration.")
@click.option("--no-fallback", is_flag=True,
              help="Do not retry a pair the detector cannot register with the other detector (SIFT <-> AKAZE).")
@click.option("--no-ecc", is_flag=True, help="Do not align featureless pairs by intensity (ECC).")
@click.option("--rounds", default=4, show_default=True, type=int,
              help="At most this many rounds of overlap prediction, registration and solving.")
@threads_option("all cores")
@click.option("--force", is_flag=True, help="Write the result even if it fits worse than the navigation.")
@click.option("--json", "as_json", is_flag=True,
              help="Print one JSON object (the summary's numbers, warnings and lines, the outputs) instead of text.")
@overwrite_option
@quiet_option
@progress_option
def optimize(navigation, camera_path, fov, resolution_at_1m, crs, degrees, depth_column, skip_bad_frames, output,
             fixes_path, fiducials_path, report_path, nav_sigma, heading_sigma, no_heading_prior, attitude_sigma,
             altitude_sigma, motion_sigma, motion_heading_sigma, no_motion, slope_sigma, flat_seafloor, detector,
             no_fallback, no_ecc, rounds, threads, deprecated_workers, force, as_json, overwrite, quiet, progress_mode,
             dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance):
    """Optimise NAVIGATION so overlapping frames agree; write it to --output.

    Then `lsgis cog OUTPUT ...` builds the globally aligned mosaic.

    \b
    Examples:
      lsgis optimize NAV.txt --camera CAMERA.json --crs EPSG:32625 --fixes FIXES.txt -o NAV_OPT.txt
      lsgis optimize NAV.txt --camera CAMERA.json --crs EPSG:32625 --report report.txt -o NAV_OPT.txt --json
      lsgis optimize NAV.txt --camera CAMERA.json --crs EPSG:32625 --dem seafloor.tif -o NAV_OPT.txt
    """
    from lsgis.workflows import optimize_from_files  # lazy: lsgis --help loads no library

    threads = chosen_threads(threads, deprecated_workers)

    def task(progress):  # a missing --crs is the library's error (lsgis.io.crs.resolve_crs), as for every command
        return optimize_from_files(
            navigation, output, crs, camera_path=camera_path, fov=fov or None, resolution_at_1m=resolution_at_1m,
            degrees=degrees, depth_column=depth_column, fixes_path=fixes_path, fiducials_path=fiducials_path,
            report_path=report_path,
            skip_bad_frames=skip_bad_frames, nav_sigma=nav_sigma,
            heading_sigma=None if no_heading_prior else heading_sigma, attitude_sigma=attitude_sigma,
            altitude_sigma=altitude_sigma, motion_sigma=None if no_motion else motion_sigma,
            motion_heading_sigma=motion_heading_sigma, slope_sigma=None if flat_seafloor else slope_sigma,
            detector=detector, fallback=not no_fallback, ecc=not no_ecc,
            max_rounds=rounds, threads=threads, force=force, progress=progress, overwrite=overwrite,
            dem=dem_source(dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance))

    report(run(task, quiet, progress_mode, as_json), as_json, _human)


def _human(result):
    output, report_path = result.output, result.report_path
    for line in result.summary():
        click.echo(line)
    click.echo(f"navigation: {output}")
    if report_path:
        click.echo(f"report:     {report_path} (layers {', '.join(result.report_layers)})")
