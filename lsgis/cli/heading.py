"""``lsgis heading``: rebuild the heading from the images and the track (seed section 2, [10]-[11])."""

from __future__ import annotations

import click

from .options import (
    chosen_threads,
    json_option,
    overwrite_option,
    progress_option,
    quiet_option,
    report,
    run,
    survey_options,
    threads_option,
)

#: Frames listed by name in the summary, at most.
LIST_LIMIT = 20


@click.command(short_help="Rebuild a missing or broken heading record from the images and the track.")
@click.argument("navigation", type=click.Path(dir_okay=False))
@survey_options
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Navigation file with the new heading (the input's layout and angle unit).")
@click.option("--window", default=20, show_default=True, type=int,
              help="Consecutive frames per set fitted to the track (the seed: 10; 20 averages drift better).")
@click.option("--step", default=1, show_default=True, type=int,
              help="A set starts every STEP frames (the window: disjoint sets, as the seed).")
@click.option("--fit", type=click.Choice(["track", "seed"]), default="track", show_default=True,
              help="track: least squares over the set; seed: its first three frames.")
@click.option("--detector", type=click.Choice(["sift", "orb", "akaze"]), default="sift", show_default=True,
              help="Features for registering consecutive frames.")
@click.option("--max-gap", default=5, show_default=True, type=int,
              help="Interpolate frames without a registration across at most this many frames.")
@click.option("--keep-unrecovered", is_flag=True,
              help="Frames that cannot be recovered or interpolated keep their recorded heading (listed) "
                   "instead of failing.")
@threads_option("1")
@json_option
@overwrite_option
@quiet_option
@progress_option
def heading(navigation, camera_path, fov, resolution_at_1m, crs, degrees, depth_column, skip_bad_frames, output, window,
            step, fit, detector, max_gap, keep_unrecovered, threads, deprecated_workers, as_json, overwrite, quiet,
            progress_mode):
    """Write NAVIGATION with each frame's heading rebuilt from consecutive-frame registrations.

    Sets of WINDOW consecutive frames are chained from their homographies and rotated onto the
    navigation track; a frame's heading is its set's rotation plus its own chained rotation.
    Positions, altitude, pitch and roll are used as recorded; the heading column is ignored.

    \b
    Examples:
      lsgis heading NAV.txt --camera CAMERA.json -o NAV_HEADING.txt
      lsgis heading NAV.txt --camera CAMERA.json --window 25 --threads 2 -o NAV_HEADING.txt
    """
    from lsgis.align.heading import HeadingOptions  # lazy: lsgis --help loads no library
    from lsgis.align.registration import RegistrationOptions  # lazy: lsgis --help loads no library
    from lsgis.workflows import heading_from_files  # lazy: lsgis --help loads no library

    threads = chosen_threads(threads, deprecated_workers, 1)
    options = HeadingOptions(step=step, fit=fit, max_gap=max_gap, keep_unrecovered=keep_unrecovered,
                             registration=RegistrationOptions(detector=detector))
    result = run(lambda progress: heading_from_files(
        navigation, output, camera_path=camera_path, fov=fov or None, resolution_at_1m=resolution_at_1m,
        degrees=degrees, depth_column=depth_column, skip_bad_frames=skip_bad_frames, crs=crs, window=window,
        options=options, threads=threads, progress=progress, overwrite=overwrite), quiet, progress_mode, as_json)
    report(result, as_json, _human)


def _human(result):
    import numpy as np  # lazy: lsgis --help loads no library

    window, output = result.window, result.output
    reg = result.registration
    counts = result.counts()
    click.echo(f"registered {int(reg.accepted.sum())} of {len(reg)} consecutive pairs "
               f"({reg.pairs_per_second:.1f} pairs/s)")
    used = result.set_used
    if used.any():
        res = result.set_residual_m[used]
        click.echo(f"{int(used.sum())} sets of up to {window} frames fitted to the track: residual median "
                   f"{float(np.median(res)):.2f} m, max {float(res.max()):.2f} m")
    for status, verb in (("interpolated", "interpolated from neighbours"),
                         ("unrecovered", "kept as recorded (no registration)")):
        frames = result.frames(status)
        if len(frames):
            names = [result.nav.images[i] for i in frames[:LIST_LIMIT]]
            more = f" and {len(frames) - LIST_LIMIT} more" if len(frames) > LIST_LIMIT else ""
            click.echo(f"{len(frames)} frame(s) {verb}: {', '.join(names)}{more}")
    click.echo(f"heading recovered for {counts.get('recovered', 0)} of {len(result.rows)} frames -> {output}")
