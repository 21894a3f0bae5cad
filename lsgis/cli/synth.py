"""``lsgis synth``: render a synthetic survey with known poses."""

from __future__ import annotations

import click

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run


@click.command(short_help="Render a synthetic survey (frames, navigation, camera, ground truth).")
@click.argument("out_dir", type=click.Path(file_okay=False))
@click.option("--frames", default=100, show_default=True, type=int, help="Number of frames.")
@click.option("--size", nargs=2, type=int, default=(576, 384), show_default=True, metavar="W H",
              help="Frame size, px.")
@click.option("--fov", nargs=2, type=float, default=(45.0, 31.0), show_default=True, metavar="H V",
              help="Horizontal and vertical field of view, deg.")
@click.option("--K", "k", nargs=4, type=float, metavar="FX FY CX CY", help="Intrinsics instead of --fov.")
@click.option("--distortion", nargs=5, type=float, metavar="K1 K2 P1 P2 K3", help="OpenCV lens distortion.")
@click.option("--lever-arm", nargs=3, type=float, default=(0.0, 0.0, 0.0), show_default=True, metavar="F S D",
              help="Camera position in body axes (forward, starboard, down), m.")
@click.option("--altitude", default=8.0, show_default=True, type=float, help="Altitude above the seafloor, m.")
@click.option("--attitude-deg", default=0.0, show_default=True, type=float, help="Pitch/roll amplitude.")
@click.option("--crab-deg", default=0.0, show_default=True, type=float, help="Heading wander amplitude.")
@click.option("--spacing", default=3.0, show_default=True, type=float, help="Along-track frame spacing, m.")
@click.option("--line-spacing", default=5.0, show_default=True, type=float, help="Between lines, m.")
@click.option("--frames-per-line", type=int, help="Frames per line (default: a square-ish survey).")
@click.option("--origin", nargs=2, type=float, default=(564300.0, 4127100.0), show_default=True, metavar="X Y",
              help="Map position of the first frame.")
@click.option("--crs", default="EPSG:32625", show_default=True, help="CRS of the navigation's x, y.")
@click.option("--colour", is_flag=True, help="RGB frames.")
@click.option("--bits", type=click.Choice(["8", "16"]), default="8", show_default=True, help="Bits per sample.")
@click.option("--format", "image_format", type=click.Choice(["png", "jpg", "tif"]), default="png", show_default=True,
              help="Frame file format (--jpeg-quality overrides it).")
@click.option("--degrees", is_flag=True, help="Write angles in degrees.")
@click.option("--no-truth", is_flag=True, help="Do not write truth.tif (nor albedo.tif, dem.tif).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the texture and poses.")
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
@click.option("--realistic", is_flag=True,
              help="A typical lamp-lit colour survey (lamps, water, vignetting, auto-exposure, noise, JPEG q85, "
                   "basalt and sand, crossing lines, 5 m altitude, 384 x 256, 120 frames); options given "
                   "explicitly override it (--format: no JPEG unless --jpeg-quality).")
@click.option("--lamps", multiple=True, nargs=3, type=float, metavar="F S D",
              help="A lamp at body position (forward, starboard, down), m; repeat for more lamps. None: uniform "
                   "light.")
@click.option("--lamp-beam-deg", type=float, help="Beam half-angle at half power, deg.  [default: 50]")
@click.option("--lamp-tilt-deg", type=float, help="Beam axes tipped from down toward the camera, deg.  [default: 0]")
@click.option("--lamp-power", type=float, help="On-axis lamp intensity (irradiance power/r²).  [default: 12.5]")
@click.option("--attenuation", nargs=3, type=float, metavar="R G B",
              help="Water attenuation per channel over lamp -> seafloor -> camera, 1/m.  [default: 0 0 0]")
@click.option("--backscatter", type=float, help="Scattering of lamp light into the camera, 1/m/sr.  [default: 0]")
@click.option("--vignetting", type=float, help="Lens fall-off strength: cos^(4*v) off axis.  [default: 0]")
@click.option("--auto-exposure/--no-auto-exposure", default=None,
              help="Scale each frame to a mean of --exposure-target (gains in synth.json).  [default: off]")
@click.option("--exposure-target", type=float, help="Auto-exposure target mean, fraction of full scale.  "
                                                    "[default: 0.4]")
@click.option("--noise", type=float, help="Sensor noise sigma at half scale, DN (read + shot noise).  [default: 0]")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), help="Write frames as JPEG at this quality.")
@click.option("--seabed", type=click.Choice(["texture", "basalt"]),
              help="Albedo: the plain noise texture or basalt tones.  [default: texture]")
@click.option("--sand", type=float, help="Fraction of the area under smooth low-texture sand.  [default: 0]")
@click.option("--relief", type=float,
              help="Relief, m: hills and a scarp of this height; frames ray-cast onto it, dem.tif written, "
                   "navigation altitude = what --altimeter reads, plus a Depth column.  [default: 0]")
@click.option("--relief-seed", type=int, help="Seed of the relief (default: --seed).")
@click.option("--seafloor-depth", type=float,
              help="With --relief: depth of the mean seafloor below the sea surface, m. The navigation gets a "
                   "Depth column (this minus the vehicle's height) and dem.tif is elevation with 0 = the sea "
                   "surface.  [default: 1700]")
@click.option("--depth-noise", type=float,
              help="With --relief: recorded depth noise sigma, m (navigation_true.txt keeps the truth).  "
                   "[default: 0]")
@click.option("--altimeter", type=click.Choice(["vertical", "dvl"]),
              help="With --relief: what the recorded altitude is: the vertical range to the seafloor, or a "
                   "4-beam Janus DVL's (beams 30 deg off down, at 45/135/225/315 deg) mean slant range x "
                   "cos 30 deg.  [default: vertical]")
@click.option("--relief-feature", "relief_features", multiple=True, type=click.Choice(["boulders", "chimney"]),
              help="With --relief: steep features on it, repeat for both: boulders (6-12 rounded bumps 0.3-0.8 m "
                   "tall, 0.5-1.5 m across), chimney (a vent column 2-4 m tall, ~0.8 m across, near the survey's "
                   "centre).")
@click.option("--albedo-cell", type=float, help="Pixel size of albedo.tif, m (default: the nadir GSD).")
@click.option("--texture-size", type=int, help="Side of the periodic seafloor texture, texels (smaller: faster, "
                                               "repeats sooner).  [default: 2048]")
@json_option
@overwrite_option
@quiet_option
@progress_option
def synth(out_dir, frames, size, fov, k, distortion, lever_arm, altitude, attitude_deg, crab_deg, spacing,
          line_spacing, frames_per_line, origin, crs, colour, bits, image_format, degrees, no_truth, seed,
          pattern, nav_drift, heading_noise, attitude_noise, altitude_noise, fix_every, fix_sigma,
          realistic, lamps, lamp_beam_deg, lamp_tilt_deg, lamp_power, attenuation, backscatter, vignetting,
          auto_exposure, exposure_target, noise, jpeg_quality, seabed, sand, relief, relief_seed, seafloor_depth,
          depth_noise, altimeter, relief_features, albedo_cell, texture_size, as_json, overwrite, quiet, progress_mode):
    """Render a lawnmower survey of a synthetic seafloor into OUT_DIR.

    Realistic frames (lamps, water, camera effects, seabed, relief): see
    docs/synth.md. A realistic survey writes albedo.tif (and dem.tif with
    relief, elevation relative to the sea surface) instead of truth.tif;
    with relief the navigation also has a Depth column.

    \b
    Examples:
      lsgis synth OUT_DIR --frames 200 --attitude-deg 3 --lever-arm 0.17 -0.06 0.25
      lsgis synth OUT_DIR --realistic
      lsgis synth OUT_DIR --realistic --relief 1 --altimeter dvl --depth-noise 0.05
      lsgis synth OUT_DIR --realistic --relief 1.5 --relief-feature boulders --relief-feature chimney
    """
    from lsgis.testing.synth import SynthOptions, make_survey, realistic_options  # lazy: lsgis --help loads no library

    ctx = click.get_current_context()
    given = {name for name in ctx.params
             if ctx.get_parameter_source(name) not in (click.core.ParameterSource.DEFAULT, None)}
    # Each entry: SynthOptions field(s) -> value, keyed by the CLI parameter it comes from.
    fields = {
        "frames": {"frames": frames}, "size": {"width": size[0], "height": size[1]},
        "fov": {"hfov_deg": fov[0], "vfov_deg": fov[1]}, "distortion": {"distortion": distortion or None},
        "lever_arm": {"lever_arm": lever_arm}, "altitude": {"altitude": altitude},
        "attitude_deg": {"attitude_deg": attitude_deg}, "crab_deg": {"crab_deg": crab_deg},
        "spacing": {"spacing": spacing}, "line_spacing": {"line_spacing": line_spacing},
        "frames_per_line": {"frames_per_line": frames_per_line}, "origin": {"origin": origin}, "crs": {"crs": crs},
        "colour": {"colour": colour}, "bits": {"bits": int(bits)}, "image_format": {"image_format": image_format},
        "degrees": {"degrees": degrees}, "no_truth": {"truth": not no_truth}, "seed": {"seed": seed},
        "pattern": {"pattern": pattern}, "nav_drift": {"nav_drift": nav_drift},
        "heading_noise": {"heading_noise_deg": heading_noise}, "attitude_noise": {"attitude_noise_deg": attitude_noise},
        "altitude_noise": {"altitude_noise": altitude_noise}, "fix_every": {"fix_every": fix_every},
        "fix_sigma": {"fix_sigma": fix_sigma},
        "lamps": {"lamps": tuple(tuple(lamp) for lamp in lamps)}, "lamp_beam_deg": {"lamp_beam_deg": lamp_beam_deg},
        "lamp_tilt_deg": {"lamp_tilt_deg": lamp_tilt_deg}, "lamp_power": {"lamp_power": lamp_power},
        "attenuation": {"attenuation": attenuation}, "backscatter": {"backscatter": backscatter},
        "vignetting": {"vignetting": vignetting}, "auto_exposure": {"auto_exposure": auto_exposure},
        "exposure_target": {"exposure_target": exposure_target}, "noise": {"noise": noise},
        "jpeg_quality": {"jpeg_quality": jpeg_quality}, "seabed": {"seabed": seabed}, "sand": {"sand": sand},
        "relief": {"relief": relief}, "relief_seed": {"relief_seed": relief_seed},
        "seafloor_depth": {"seafloor_depth": seafloor_depth}, "depth_noise": {"depth_noise": depth_noise},
        "altimeter": {"altimeter": altimeter}, "relief_features": {"relief_features": tuple(relief_features)},
        "albedo_cell": {"albedo_cell": albedo_cell}, "texture_size": {"texture_size": texture_size},
    }
    # Without --realistic every idealised option applies as before; the realistic
    # ones (and, with --realistic, every option) only when given.
    idealised = ("frames", "size", "fov", "distortion", "lever_arm", "altitude", "attitude_deg", "crab_deg",
                 "spacing", "line_spacing", "frames_per_line", "origin", "crs", "colour", "bits", "image_format",
                 "degrees", "no_truth", "seed", "pattern", "nav_drift", "heading_noise", "attitude_noise",
                 "altitude_noise", "fix_every", "fix_sigma")
    chosen = {}
    for name, values in fields.items():
        if name in given or (not realistic and name in idealised):
            chosen.update(values)
    if realistic and "image_format" in given and "jpeg_quality" not in given:
        chosen["jpeg_quality"] = None  # an explicit --format replaces the preset's JPEG
    opts = realistic_options(**chosen) if realistic else SynthOptions(**chosen)
    if k:
        opts.fx, opts.fy, opts.cx, opts.cy = k
    report(run(lambda progress: make_survey(out_dir, opts, progress, overwrite=overwrite), quiet, progress_mode,
               as_json), as_json, _human)


def _human(paths):
    click.echo(f"survey: {paths['navigation']} with {len(paths['pose']['x'])} frames; camera {paths['camera']}")
    truth = [str(paths[k]) for k in ("truth", "albedo", "dem") if k in paths]
    if truth:
        click.echo(f"truth:  {', '.join(truth)}")
