"""``lsgis cog``: a navigation file to a COG mosaic and a GeoPackage."""

from __future__ import annotations

import click

from lsgis.errors import OptionError

from .options import (
    co_option,
    config_option,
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


@click.command(short_help="Navigation-based mosaic: COG + GeoPackage.")
@click.argument("navigation", type=click.Path(dir_okay=False), required=False)
@click.option("--gmml", "gmml_path", type=click.Path(dir_okay=False),
              help="Instead of NAVIGATION: a GMML file (lsgis gmml); it holds the camera and CRS, "
                   "and its homographies place the frames.")
@survey_options
@dem_options
@click.option("--pixel-size", type=float, help="Mosaic pixel size, m [default: median ground sampling distance].")
@click.option("--max-overlap", type=float, metavar="F",
              help="Only frames that the kept earlier frames cover at most F of (the seed's subset: 0.05).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Mosaic COG path.")
@click.option("--gpkg", type=click.Path(dir_okay=False), help="GeoPackage path [default: beside the mosaic].")
@click.option("--blend", default="multiband", show_default=True,
              type=click.Choice(["multiband", "nadir", "last", "first", "mean"]),
              help="How overlapping frames combine: multiband = fine detail from the nearest-nadir frame, "
                   "coarser bands blended over wider seams (no visible seams); nadir = each pixel from the "
                   "nearest-nadir frame alone (the earlier default); mean = average of all.")
@click.option("--compress", default="DEFLATE", show_default=True,
              type=click.Choice(["DEFLATE", "LZW", "ZSTD", "JPEG", "WEBP", "NONE"], case_sensitive=False),
              help="The mosaic COG's compression: DEFLATE and LZW every GIS reads; JPEG and WEBP are lossy.")
@click.option("--coverage-cell", default=0.1, show_default=True, type=float, help="Coverage raster cell, m.")
@click.option("--mask", "mask", default="internal", show_default=True,
              type=click.Choice(["internal", "alpha", "nodata"]),
              help="How the COG marks pixels no frame saw: internal = a TIFF internal mask; alpha = an alpha band; "
                   "nodata = nodata 0, valid zeros written as 1 (docs/arcgis.md says which to pick).")
@coverage_tif_option
@click.option("--stac", is_flag=True, help="Also write a STAC Item beside the mosaic (<mosaic stem>.stac.json).")
@click.option("--frames-dir", type=click.Path(file_okay=False), help="Also write each frame as a GeoTIFF here.")
@click.option("--workers", type=int,
              help="Worker processes (N >= 2), or 1 for one thread [default: one process, a thread per core]; "
                   "any choice gives the same mosaic.")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on this dask.distributed scheduler (workers must see the frames and the output folder).")
@click.option("--scheduler-timeout", type=click.FloatRange(min=0, min_open=True), default=20.0, show_default=True,
              metavar="SECONDS", help="How long to wait for --scheduler before saying it cannot be reached.")
@click.option("--no-correction", is_flag=True,
              help="Raw pixels: no lamp correction (by default each frame is divided by the survey's lamp "
                   "fall-off at its altitude and by one gain per colour channel so overlaps agree).")
@click.option("--clahe", is_flag=True, help="Equalise each frame with CLAHE (as the seed's LUSTRE'96 frames); "
              "replaces the lamp correction.")
@click.option("--normalise-gain", is_flag=True, help="One luminance gain per frame so overlapping frames agree; "
              "replaces the lamp correction.")
@click.option("--vignetting", is_flag=True, help="Divide frames by the survey's smoothed median frame; "
              "replaces the lamp correction.")
@click.option("--resume", is_flag=True, help="Reuse the finished parts of an interrupted run of the same job.")
@co_option
@config_option
@json_option
@overwrite_option
@quiet_option
@progress_option
def cog(navigation, gmml_path, camera_path, fov, resolution_at_1m, crs, degrees, depth_column, skip_bad_frames,
        dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance, pixel_size,
        max_overlap, output, gpkg, blend, compress, coverage_cell, mask, no_coverage_tif, stac, frames_dir, workers,
        scheduler, scheduler_timeout, no_correction, clahe, normalise_gain, vignetting, resume, creation_options,
        gdal_options, as_json, overwrite, quiet, progress_mode):
    """Build the navigation-based mosaic of NAVIGATION (the seed's Table A1 layout) or of --gmml FILE.

    \b
    Examples:
      lsgis cog NAV.txt --camera CAMERA.json --crs EPSG:32625 -o mosaic.tif
      lsgis cog NAV.txt --camera CAMERA.json --crs EPSG:32625 --max-overlap 0.05 --pixel-size 0.015 -o mosaic.tif
      lsgis cog --gmml survey.gmml --blend nadir --no-correction -o mosaic.tif --json
      lsgis cog NAV.txt --camera CAMERA.json --crs EPSG:32625 --co BLOCKSIZE=256 --overwrite -o mosaic.tif
      lsgis cog NAV.txt --camera CAMERA.json --crs EPSG:32625 --dem seafloor.tif -o mosaic.tif
    """
    from lsgis.mosaic.options import MosaicOptions  # lazy: lsgis --help loads no library
    from lsgis.workflows import mosaic_from_files, mosaic_from_gmml  # lazy: lsgis --help loads no library

    def task(progress):
        options = MosaicOptions(pixel_size=pixel_size, blend=blend, compress=compress, coverage_cell=coverage_cell,
                                skip_bad_frames=skip_bad_frames, workers=workers, scheduler=scheduler,
                                scheduler_timeout=scheduler_timeout, resume=resume, clahe=clahe,
                                normalise_gain=normalise_gain, vignetting=vignetting,
                                correction="none" if no_correction else "lamp", mask=mask,
                                coverage_tif=not no_coverage_tif, stac=stac, overwrite=overwrite,
                                creation_options=creation_options, gdal_options=gdal_options)
        common = dict(options=options, gpkg_path=gpkg, frames_dir=frames_dir, max_overlap=max_overlap,
                      progress=progress)
        if (navigation is None) == (gmml_path is None):
            raise OptionError("give NAVIGATION or --gmml FILE, not both" if navigation else
                              "give NAVIGATION or --gmml FILE")
        if gmml_path is not None:
            extra = [n for n, v in (("--camera", camera_path), ("--fov", fov), ("--degrees", degrees),
                                    ("--resolution-at-1m", resolution_at_1m), ("--dem", dem_path),
                                    ("--depth-column", depth_column)) if v]
            if extra:
                raise OptionError("--gmml: the GMML file holds the camera and radians; "
                                  f"drop {', '.join(extra)}")
            return mosaic_from_gmml(gmml_path, output, crs=crs, **common)
        return mosaic_from_files(navigation, output, crs=crs, camera_path=camera_path, fov=fov or None,
                                 resolution_at_1m=resolution_at_1m, degrees=degrees, depth_column=depth_column,
                                 dem=dem_source(dem_path, dem_band, dem_depth_positive, altimeter,
                                                altitude_smoothing, altitude_tolerance), **common)

    report(run(task, quiet, progress_mode, as_json), as_json, _human)


def _human(result):
    g = result.grid
    if result.pixel_size_default:
        click.echo(f"pixel size: {g.pixel_size:.6g} m (median ground sampling distance)", err=True)
    click.echo(f"mosaic: {result.mosaic} ({g.width} x {g.height} px, {g.pixel_size:.6g} m, "
               f"{result.frames_used} frames)")
    click.echo(f"gpkg:   {result.gpkg} (layers footprints, track, coverage, seamlines)")
    if result.coverage_tif:
        click.echo(f"coverage: {result.coverage_tif}")
    if result.stac:
        click.echo(f"stac:   {result.stac}")
    if result.frames_dir:
        click.echo(f"frames: {result.frames_dir}/")
