"""``lsgis compare``: co-register two mosaics of one area, write their difference and a change mask."""

from __future__ import annotations

import click

from .options import json_option, overwrite_option, progress_option, quiet_option, report, run


@click.command(short_help="Temporal comparison: co-register two mosaics, difference + change mask.")
@click.argument("a", type=click.Path(dir_okay=False))
@click.argument("b", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Difference COG (float32, b - a on a's grid).")
@click.option("--changes", type=click.Path(dir_okay=False),
              help="Change-mask COG (uint8: 1 changed, 0 not, 255 no data) [default: OUTPUT stem + .changes.tif].")
@click.option("--k-sigma", default=4.0, show_default=True, type=float,
              help="Changed where |diff| exceeds this many robust standard deviations.")
@click.option("--threshold", type=float, help="An absolute |diff| threshold instead of --k-sigma.")
@click.option("--shift", nargs=2, type=float, metavar="DX DY",
              help="Use this shift of B against A (metres) instead of estimating it.")
@click.option("--clean", "clean_px", default=1, show_default=True, type=int,
              help="Radius (px) of the opening that drops isolated changed pixels; 0 keeps all.")
@click.option("--compress", default="DEFLATE", show_default=True,
              type=click.Choice(["DEFLATE", "LZW", "ZSTD", "NONE"], case_sensitive=False),
              help="Compression of the difference COG.")
@json_option
@overwrite_option
@quiet_option
@progress_option
def compare(a, b, output, changes, k_sigma, threshold, shift, clean_px, compress, as_json, overwrite, quiet,
            progress_mode):
    """Compare mosaic B (later survey) with mosaic A (reference) of the same area.

    The shift reported is where a feature sits in B minus where it sits in A, metres (x east, y north).

    \b
    Examples:
      lsgis compare before.tif after.tif -o diff.tif
      lsgis compare before.tif after.tif -o diff.tif --changes changes.gpkg --json
    """
    from lsgis.products.compare import compare_mosaics  # lazy: lsgis --help loads no library

    def task(progress):
        return compare_mosaics(a, b, output, changes_path=changes, k_sigma=k_sigma, threshold=threshold,
                               shift=shift or None, clean_px=clean_px, compress=compress, progress=progress,
                               overwrite=overwrite)

    report(run(task, quiet, progress_mode, as_json), as_json, _human)


def _human(r):
    how = f"estimated on {r.blocks} blocks, spread {r.spread * 1000:.1f} mm" if r.blocks else "given"
    click.echo(f"shift of B against A: dx {r.shift[0]:+.4f} m, dy {r.shift[1]:+.4f} m "
               f"({r.shift_px[0]:+.2f}, {r.shift_px[1]:+.2f} px; {how})")
    click.echo(f"difference: {r.difference} (robust sigma {r.sigma:.3g}, threshold {r.threshold:.3g})")
    click.echo(f"changes:    {r.changes} ({r.changed_area:.3g} m2 changed, {100 * r.changed_fraction:.2f}% "
               f"of {r.common_area:.3g} m2 in common)")
