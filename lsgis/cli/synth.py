"""``lsgis synth``: render a synthetic survey with known poses."""

from __future__ import annotations

import click

from .options import progress_option, quiet_option, run


@click.command(short_help="Render a synthetic survey (frames, navigation, camera, ground truth).")
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--frames", default=100, show_default=True, type=int)
@click.option("--size", nargs=2, type=int, default=(576, 384), show_default=True, metavar="W H")
@click.option("--fov", nargs=2, type=float, default=(45.0, 31.0), show_default=True, metavar="H V")
@click.option("--K", "k", nargs=4, type=float, metavar="FX FY CX CY", help="Intrinsics instead of --fov.")
@click.option("--distortion", nargs=5, type=float, metavar="K1 K2 P1 P2 K3")
@click.option("--lever-arm", nargs=3, type=float, default=(0.0, 0.0, 0.0), show_default=True, metavar="F S D")
@click.option("--altitude", default=8.0, show_default=True, type=float)
@click.option("--attitude-deg", default=0.0, show_default=True, type=float, help="Pitch/roll amplitude.")
@click.option("--crab-deg", default=0.0, show_default=True, type=float, help="Heading wander amplitude.")
@click.option("--spacing", default=3.0, show_default=True, type=float, help="Along-track frame spacing, m.")
@click.option("--line-spacing", default=5.0, show_default=True, type=float, help="Between lines, m.")
@click.option("--frames-per-line", type=int)
@click.option("--origin", nargs=2, type=float, default=(564300.0, 4127100.0), show_default=True, metavar="X Y")
@click.option("--crs", default="EPSG:32625", show_default=True)
@click.option("--colour", is_flag=True, help="RGB frames.")
@click.option("--bits", type=click.Choice(["8", "16"]), default="8", show_default=True)
@click.option("--format", "image_format", type=click.Choice(["png", "jpg", "tif"]), default="png", show_default=True)
@click.option("--degrees", is_flag=True, help="Write angles in degrees.")
@click.option("--no-truth", is_flag=True, help="Do not write truth.tif.")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--pattern", type=click.Choice(["lawnmower", "grid"]), default="lawnmower", show_default=True,
              help="grid: north-south lines, then east-west lines crossing them.")
@click.option("--nav-drift", default=0.0, show_default=True, type=float,
              help="Recorded navigation: random-walk position drift reaching this many metres (truth kept in "
                   "navigation_true.txt).")
@click.option("--heading-noise", default=0.0, show_default=True, type=float, help="Recorded heading noise, deg.")
@click.option("--attitude-noise", default=0.0, show_default=True, type=float, help="Recorded pitch/roll noise, deg.")
@click.option("--altitude-noise", default=0.0, show_default=True, type=float, help="Recorded altitude noise, m.")
@click.option("--fix-every", default=0, show_default=True, type=int,
              help="Write fixes.txt with every Nth frame's true position (0: none).")
@click.option("--fix-sigma", default=0.1, show_default=True, type=float, help="Fix noise, m.")
@quiet_option
@progress_option
def synth(out_dir, frames, size, fov, k, distortion, lever_arm, altitude, attitude_deg, crab_deg, spacing,
          line_spacing, frames_per_line, origin, crs, colour, bits, image_format, degrees, no_truth, seed,
          pattern, nav_drift, heading_noise, attitude_noise, altitude_noise, fix_every, fix_sigma,
          quiet, progress_mode):
    """Render a lawnmower survey of a synthetic seafloor into OUT_DIR."""
    from ..synth import SynthOptions, make_survey

    opts = SynthOptions(frames=frames, width=size[0], height=size[1], hfov_deg=fov[0], vfov_deg=fov[1],
                        distortion=distortion or None, lever_arm=lever_arm, altitude=altitude,
                        attitude_deg=attitude_deg, crab_deg=crab_deg, spacing=spacing, line_spacing=line_spacing,
                        frames_per_line=frames_per_line, origin=origin, crs=crs, colour=colour, bits=int(bits),
                        image_format=image_format, degrees=degrees, truth=not no_truth, seed=seed,
                        pattern=pattern, nav_drift=nav_drift, heading_noise_deg=heading_noise,
                        attitude_noise_deg=attitude_noise, altitude_noise=altitude_noise, fix_every=fix_every,
                        fix_sigma=fix_sigma)
    if k:
        opts.fx, opts.fy, opts.cx, opts.cy = k
    paths = run(lambda progress: make_survey(out_dir, opts, progress), quiet, progress_mode)
    click.echo(f"survey: {paths['navigation']} with {frames} frames; camera {paths['camera']}")
