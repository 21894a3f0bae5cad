"""``lsgis frames``: which frames see a point or an area (from the survey GeoPackage)."""

from __future__ import annotations

import click

from lsgis.errors import OptionError

from .options import chosen, dem_options, dem_source, progress_option, quiet_option, renamed_option, report, run


@click.command(short_help="Frames whose footprint sees a point or area, nearest nadir first.")
@click.argument("gpkg", type=click.Path(dir_okay=False))
@click.option("--point", nargs=2, type=float, metavar="X Y", help="Frames whose footprint contains this point.")
@click.option("--bbox", nargs=4, type=float, metavar="XMIN YMIN XMAX YMAX",
              help="Frames whose footprint meets this box.")
@click.option("--wkt", help="Frames whose footprint meets this geometry (WKT, the GeoPackage's CRS).")
@click.option("--polygon", metavar="FILE[:LAYER]",
              help="Frames whose footprint meets these polygons (any vector file; reprojected if needed).")
@click.option("--index", "indices", type=int, multiple=True,
              help="These frames (navigation row, 0-based), by number; repeatable.")
@click.option("--layer", default="footprints", show_default=True,
              help="The GeoPackage layer of frame footprints to query.")
@click.option("--images-dir", type=click.Path(file_okay=False),
              help="Folder the image paths are relative to [default: the navigation's, else the GeoPackage's].")
@click.option("--limit", type=int, help="At most this many frames.")
@click.option("--json", "as_json", is_flag=True,
              help='Print one JSON object, {"gpkg", "count", "frames": [...]}, instead of a table (docs/json.md).')
@click.option("--frames-dir", type=click.Path(file_okay=False),
              help="Also write the frames found as GeoTIFFs here, on the mosaic's grid, as lsgis cog --frames-dir "
                   "does (needs --navigation and the camera).")
@renamed_option("--geotiff-dir", "frames_dir", "--frames-dir")
@click.option("--overwrite", is_flag=True, help="Rebuild frame GeoTIFFs already in --frames-dir (default: reuse them).")
@click.option("--navigation", type=click.Path(dir_okay=False), help="The survey's navigation file.")
@click.option("--camera", "camera_path", type=click.Path(dir_okay=False), help="Camera JSON file.")
@click.option("--fov", nargs=2, type=float, metavar="H V", help="Instead of --camera: field of view, degrees.")
@click.option("--resolution-at-1m", type=float, metavar="R", help="Instead of --camera: m per pixel at 1 m.")
@click.option("--crs", help="CRS for the GeoTIFFs [default: the GeoPackage's].")
@click.option("--degrees", is_flag=True, help="The navigation's angles are degrees.")
@click.option("--pixel-size", type=float, help="GeoTIFF pixel size, m [default: as lsgis cog's].")
@dem_options
@quiet_option
@progress_option
def frames(gpkg, point, bbox, wkt, polygon, indices, layer, images_dir, limit, as_json, frames_dir,
           deprecated_frames_dir, overwrite, navigation, camera_path, fov, resolution_at_1m, crs, degrees, pixel_size,
           dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing, altitude_tolerance, quiet,
           progress_mode):
    """List the frames of GPKG (a survey GeoPackage) that see a place, nearest nadir first.

    With a mosaic's GeoPackage (it has the seamlines layer), "<- mosaic" marks
    the frame the mosaic took the point from (for an area: every frame it took
    pixels from); --json gives it as "taken_from" (null without seamlines).

    \b
    Examples:
      lsgis frames mosaic.gpkg --point 564310.2 4127093.5
      lsgis frames mosaic.gpkg --bbox 564300 4127080 564320 4127100 --limit 20 --json
    """
    from lsgis.workflows import query_frames  # lazy: lsgis --help loads no library

    frames_dir = chosen(frames_dir, deprecated_frames_dir, "--geotiff-dir", "--frames-dir")

    def task(progress):
        given = [name for name, v in (("--point", point), ("--bbox", bbox), ("--wkt", wkt),
                                      ("--polygon", polygon), ("--index", indices)) if v]
        if len(given) != 1:
            raise OptionError("give one of --point X Y, --bbox XMIN YMIN XMAX YMAX, --wkt WKT, --polygon FILE "
                              "or --index I"
                              + (f" (got {' and '.join(given)})" if given else ""))
        return query_frames(gpkg, _geometry(point, bbox, wkt) if point or bbox or wkt else None,
                            indices=indices or None, polygon=polygon, layer=layer, base_dir=images_dir,
                            limit=limit, frames_dir=frames_dir, navigation=navigation, crs=crs,
                            camera_path=camera_path, fov=fov or None, resolution_at_1m=resolution_at_1m,
                            degrees=degrees, pixel_size=pixel_size, progress=progress, overwrite=overwrite,
                            dem=dem_source(dem_path, dem_band, dem_depth_positive, altimeter, altitude_smoothing,
                                           altitude_tolerance))

    report(run(task, quiet, progress_mode, as_json), as_json, _human)


def _human(result):
    found = result.frames
    if not found:
        click.echo("no frame sees it", err=True)
        return
    for f in found:
        click.echo(f"{f['index']:6d}  {f['distance_m']:8.2f} m  {f['path'] or f['image'] + ' (not found)'}"
                   + (f"  -> {f['geotiff']}" if "geotiff" in f else "")
                   + ("  <- mosaic" if f.get("taken_from") else ""))


def _geometry(point, bbox, wkt):
    import shapely  # lazy: lsgis --help loads no library


    if point:
        return shapely.Point(*point)
    if bbox:
        xmin, ymin, xmax, ymax = bbox
        if not (xmax > xmin and ymax > ymin):
            raise OptionError("--bbox: give XMIN YMIN XMAX YMAX with XMAX > XMIN and YMAX > YMIN")
        return shapely.box(xmin, ymin, xmax, ymax)
    from lsgis.products.query import geometry_from_wkt  # lazy: lsgis --help loads no library

    return geometry_from_wkt(wkt)
