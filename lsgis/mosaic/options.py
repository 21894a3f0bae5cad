"""How a mosaic is made: one typed bag of options (:class:`MosaicOptions`), checked in one place."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from lsgis.errors import OptionError
from lsgis.mosaic.blend import BLEND_METHODS, DEFAULT_BLEND
from lsgis.mosaic.cog import check_mask, cog_profile
from lsgis.mosaic.engine import SCHEDULER_TIMEOUT
from lsgis.mosaic.illumination import CORRECTIONS, DEFAULT_CORRECTION


@dataclass(frozen=True)
class MosaicOptions:
    """The options of :func:`lsgis.workflows.build_mosaic` (``lsgis cog``'s flags), with their defaults.

    Attributes
    ----------
    pixel_size : float, optional
        Metres; default the median ground sampling distance of the frames.
    blend : str
        A key of :data:`lsgis.mosaic.blend.BLEND_METHODS`; default ``"multiband"``
        (seam-free), ``"nadir"`` the earlier default.
    correction : str
        ``"lamp"`` (default): each frame divided by the survey's lamp flat
        field at its altitude and by one gain per colour channel
        (:func:`lsgis.mosaic.illumination.plan_correction`); ``"none"``: raw pixels.
    clahe, normalise_gain, vignetting : bool
        The earlier illumination corrections (:mod:`lsgis.mosaic.illumination`):
        CLAHE, one gain per frame so overlaps agree, and division by the
        survey's smoothed median frame. Any of them replaces ``correction``.
    compress : str
        A key of :data:`lsgis.mosaic.cog.COG_PROFILES`.
    creation_options : dict, optional
        GDAL COG creation options over ``compress``'s profile, e.g. ``{"BLOCKSIZE": 256}``.
    mask : str
        How the COG marks pixels no frame saw (:data:`lsgis.mosaic.cog.MASK_MODES`):
        ``"internal"`` (default) a TIFF internal mask, ``"alpha"`` an alpha
        band, ``"nodata"`` nodata 0 with valid zeros written as 1.
    coverage_cell : float
        Cell size of the GeoPackage's coverage raster, metres.
    coverage_tif : bool
        Also write the coverage counts as a COG beside the GeoPackage
        (:func:`lsgis.products.gpkg.coverage_tif_path`).
    stac : bool
        Also write a STAC Item beside the mosaic (:mod:`lsgis.products.stac`).
    skip_bad_frames : bool
        Drop frames that fail to decode, with a warning each, instead of failing.
    workers : int, optional
        Local worker processes (>= 2), or 1 for one thread; default one
        process, a thread per core. The result is the same for any number.
    scheduler : str, optional
        Address of a dask.distributed scheduler to run the parts on instead.
    scheduler_timeout : float
        Seconds to wait for ``scheduler`` before failing.
    resume : bool
        Reuse the parts an interrupted run of the same job finished.
    overwrite : bool
        Replace outputs that exist (default); False refuses them before any
        work (``lsgis cog`` without ``--overwrite``).
    gdal_options : dict, optional
        GDAL configuration options for the whole run, worker processes
        included (:func:`lsgis._env.gdal_options`).
    seamlines, statistics, keep_frames : bool
        The GeoPackage's ``seamlines`` layer, the COG's ``STATISTICS_*``, and
        the frames the lamp correction decodes kept for the compositor
        (:mod:`lsgis.mosaic.framestore`): False only to measure what each costs.
    """

    pixel_size: float | None = None
    blend: str = DEFAULT_BLEND
    correction: str = DEFAULT_CORRECTION
    clahe: bool = False
    normalise_gain: bool = False
    vignetting: bool = False
    compress: str = "DEFLATE"
    creation_options: dict | None = None
    mask: str = "internal"
    coverage_cell: float = 0.1
    coverage_tif: bool = True
    stac: bool = False
    skip_bad_frames: bool = False
    workers: int | None = None
    scheduler: str | None = None
    scheduler_timeout: float = SCHEDULER_TIMEOUT
    resume: bool = False
    overwrite: bool = True
    gdal_options: dict | None = None
    seamlines: bool = True
    statistics: bool = True
    keep_frames: bool = True

    @property
    def earlier_corrections(self) -> bool:
        """Whether CLAHE, per-frame gains or vignetting replace the lamp correction."""
        return bool(self.clahe or self.normalise_gain or self.vignetting)

    @property
    def lamp(self) -> bool:
        """Whether the lamp model corrects the frames (it decodes every frame while planning)."""
        return self.correction == "lamp" and not self.earlier_corrections

    def profile(self) -> dict:
        """The COG creation options: ``compress``'s profile with ``creation_options`` over it."""
        return cog_profile(self.compress, **(self.creation_options or {}))

    def check(self) -> MosaicOptions:
        """Refuse values lsgis does not offer, naming the option; returns ``self``.

        Raises
        ------
        OptionError
        """
        w = self.workers
        if w is not None and (isinstance(w, bool) or not isinstance(w, int) or w < 1):
            raise OptionError("workers", f"1 (one thread) or more (processes), got {w!r}")
        if self.blend not in BLEND_METHODS:
            raise OptionError("blend", f"{self.blend!r} is not one of {', '.join(BLEND_METHODS)}")
        if self.correction not in CORRECTIONS:
            raise OptionError("correction", f"{self.correction!r} is not one of {', '.join(CORRECTIONS)}")
        check_mask(self.mask, self.profile()["compress"])
        if not (isinstance(self.scheduler_timeout, (int, float)) and math.isfinite(self.scheduler_timeout)
                and self.scheduler_timeout > 0):
            raise OptionError("scheduler_timeout", f"must be a positive number of seconds, got "
                                                   f"{self.scheduler_timeout!r}")
        return self


#: The names :class:`MosaicOptions` has (a keyword that is one of them is an option).
OPTION_NAMES = frozenset(f.name for f in dataclasses.fields(MosaicOptions))


def mosaic_options(options: MosaicOptions | None = None, **fields) -> MosaicOptions:
    """``options`` (default :class:`MosaicOptions`) with ``fields`` over it, checked.

    Raises
    ------
    TypeError
        A keyword that is no option (as a misspelt keyword argument would).
    OptionError
        A value :meth:`MosaicOptions.check` refuses.
    """
    unknown = sorted(set(fields) - OPTION_NAMES)
    if unknown:
        raise TypeError(f"unexpected mosaic option {unknown[0]!r} (one of {', '.join(sorted(OPTION_NAMES))})")
    return dataclasses.replace(options or MosaicOptions(), **fields).check()
