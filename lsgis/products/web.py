"""A static web viewer of a survey: a folder any web server or object store serves (``lsgis web``).

:func:`write_site` writes

- ``index.html``, the page, with the site's settings inline (CRS as a proj4
  definition from pyproj, extent, file names);
- ``lsgis-web.js`` and ``lsgis-web.css``, OpenLayers with geotiff.js and
  proj4js bundled (no CDN; built from ``web/`` by ``make web-assets``), and
  ``THIRD-PARTY-LICENSES.txt`` with the licence of every package in them;
- ``mosaic.tif``, a copy of the mosaic COG: the browser reads only the tiles
  of the overview it shows, by HTTP range requests;
- ``footprints.geojson`` (navigation index, image, camera centre ``x, y``:
  the nadir, altitude, heading, thumbnail) and ``track.geojson``, in the
  survey's CRS, from the GeoPackage;
- ``thumbs/<index>.jpg``, small JPEGs of the frames whose image is found.

A click on the map lists the frames whose footprint holds the place, nearest
nadir first (the order of :func:`lsgis.products.query.find_frames`). The folder
appears whole: it is written under a temporary name beside its final place
and renamed. :func:`serve` serves a site on 127.0.0.1 with Range support,
for a local look (Python's ``http.server`` ignores Range).
"""

from __future__ import annotations

import contextlib
import email.utils
import hashlib
import html
import http.server
import ipaddress
import json
import math
import os
import shutil
import threading
import uuid
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyogrio
import pyproj
import rasterio
import rasterio.errors
import shapely

from lsgis.errors import InputError, OptionError, OutputError
from lsgis.io.output import write_error
from lsgis.products.query import _open_footprints, _read
from lsgis.progress import Stages
from lsgis.results import crs_name, plain

#: The bundled viewer (package data, built from web/ by ``make web-assets``).
ASSETS_DIR = Path(__file__).with_name("web_assets")
#: Copied into every site as they are.
ASSET_FILES = ("lsgis-web.js", "lsgis-web.css", "THIRD-PARTY-LICENSES.txt")
#: Written last into a site: marks a folder as one ``write_site`` may replace.
MANIFEST = "lsgis-web.json"
#: Longest side of a thumbnail, px, and its JPEG quality.
THUMB_SIDE = 320
THUMB_QUALITY = 80
#: geotiff.js reads the COG in blocks of this many bytes (its default, 64 KiB, reads up to
#: 64 KiB past each tile; 16 KiB keeps the overshoot small for a few more requests).
BLOCK_SIZE = 16384
#: Per site file: the media type a server should send (also used by :func:`serve`).
MEDIA_TYPES = {".geojson": "application/geo+json", ".tif": "image/tiff", ".js": "text/javascript",
               ".css": "text/css", ".html": "text/html; charset=utf-8", ".json": "application/json",
               ".jpg": "image/jpeg", ".txt": "text/plain; charset=utf-8"}


@dataclass
class WebResult:
    """What :func:`write_site` wrote."""

    site: Path
    index: Path
    mosaic: Path
    crs: str
    frames: int
    thumbnails: int
    missing_images: int
    bytes: int
    replaced: bool = False
    files: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """``lsgis web --json`` (docs/json.md)."""
        return plain({"site": self.site, "index": self.index, "mosaic": self.mosaic, "crs": self.crs,
                      "frames": self.frames, "thumbnails": self.thumbnails,
                      "missing_images": self.missing_images, "bytes": self.bytes, "replaced": self.replaced,
                      "files": self.files})


def proj4_definition(crs) -> str:
    """The proj4 string proj4js needs for ``crs`` (anything pyproj reads).

    Examples
    --------
    >>> proj4_definition("EPSG:32625")
    '+proj=utm +zone=25 +datum=WGS84 +units=m +no_defs'
    """
    with warnings.catch_warnings():
        # pyproj warns that a proj4 string loses information (datum grids, names): proj4js takes no more.
        warnings.simplefilter("ignore", UserWarning)
        text = pyproj.CRS.from_user_input(crs).to_proj4()
    # "+type=crs" is PROJ's own marker; proj4js does not know it.
    return " ".join(t for t in text.split() if t != "+type=crs")


def _check_mosaic(path: Path) -> dict:
    """The mosaic's georeferencing; fails unless it is a tiled GeoTIFF with overviews (a COG)."""
    if not path.is_file():
        raise InputError(path, "no such mosaic file")
    try:
        with rasterio.open(path) as src:
            if src.driver != "GTiff":
                raise InputError(path, f"a {src.driver} file; the viewer reads a Cloud-Optimized GeoTIFF")
            if src.crs is None:
                raise InputError(path, "has no CRS")
            if not src.crs.is_projected:
                raise InputError(path, f"CRS {crs_name(src.crs)} is not projected")
            block_h, block_w = src.block_shapes[0]
            if not src.profile.get("tiled", False) and max(src.width, src.height) > 512:
                raise InputError(path, "not tiled: the browser would read whole strips; "
                                       "write it with lsgis cog (a Cloud-Optimized GeoTIFF)")
            if max(src.width, src.height) > 2 * max(block_w, block_h) and not src.overviews(1):
                raise InputError(path, "has no overviews: the first view would read the whole mosaic; "
                                       "write it with lsgis cog (a Cloud-Optimized GeoTIFF)")
            return {"crs": src.crs, "bounds": tuple(src.bounds), "pixel_size": float(abs(src.res[0])),
                    "width": src.width, "height": src.height, "count": src.count}
    except rasterio.errors.RasterioIOError as exc:
        raise InputError(path, f"cannot read the mosaic: {exc}") from None


def _same_crs(a, b) -> bool:
    return pyproj.CRS.from_user_input(a).equals(pyproj.CRS.from_user_input(b), ignore_axis_order=True)


def _geojson(path: Path, geoms, properties: list, crs) -> None:
    """A GeoJSON FeatureCollection in the survey's CRS (named in the old ``crs`` member when it has an EPSG code)."""
    # Millimetres are finer than any mosaic pixel and keep the file a third shorter.
    rounded = shapely.transform(geoms, lambda xy: np.round(xy, 3))
    geometries = shapely.to_geojson(rounded)
    collection = {"type": "FeatureCollection"}
    epsg = crs.to_epsg()
    if epsg:
        collection["crs"] = {"type": "name", "properties": {"name": f"urn:ogc:def:crs:EPSG::{epsg}"}}
    head = json.dumps(collection)[:-1] + ', "features": ['
    with open(path, "w", encoding="utf-8") as out:
        out.write(head)
        for i, (g, p) in enumerate(zip(geometries, properties)):
            out.write(("," if i else "") + '\n{"type": "Feature", "geometry": ' + g + ', "properties": '
                      + json.dumps(p) + "}")
        out.write("\n]}\n")


def _image_path(image: str, images_dir: Path) -> Path | None:
    """The frame's file: its navigation path under ``images_dir``, else its name directly in it."""
    for candidate in (Path(image) if os.path.isabs(image) else images_dir / image, images_dir / Path(image).name):
        if candidate.is_file():
            return candidate
    return None


def write_thumbnail(image_path: Path, out_path: Path, side: int = THUMB_SIDE) -> None:
    """A JPEG of a frame at most ``side`` px on its longest side (16-bit frames scaled to 8 bits).

    Raises
    ------
    InputError
        OpenCV cannot read the image.
    """
    img = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(image_path, "cannot read the image (not a format OpenCV reads, or damaged)")
    if img.dtype != np.uint8:
        top = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else max(float(img.max()), 1e-12)
        img = np.clip(img.astype(np.float32) * (255.0 / top), 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    scale = side / max(img.shape[:2])
    if scale < 1:
        size = (max(1, round(img.shape[1] * scale)), max(1, round(img.shape[0] * scale)))
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    if not cv2.imwrite(str(out_path), img, [cv2.IMWRITE_JPEG_QUALITY, THUMB_QUALITY]):
        raise OutputError(f"{out_path}: cannot write the thumbnail")


def _copy(src: Path, dst: Path, report) -> None:
    """Copy in chunks, reporting the fraction done (a mosaic may be tens of GB)."""
    total = max(src.stat().st_size, 1)
    done = 0
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        while chunk := fin.read(1 << 24):
            fout.write(chunk)
            done += len(chunk)
            report(done / total)
    shutil.copystat(src, dst)


def _page(site: dict) -> str:
    template = (ASSETS_DIR / "index.html").read_text(encoding="utf-8")
    # "</" inside the inline JSON would end the <script> element early.
    settings = json.dumps(site, indent=1).replace("</", "<\\/")
    return template.replace("{{TITLE}}", html.escape(site["title"])).replace("{{SITE}}", settings)


def _check_out_dir(out_dir: Path, inputs) -> bool:
    """Whether ``out_dir`` holds an earlier site to replace; fails on a folder that is neither one nor empty."""
    for item in inputs:
        if item is not None and Path(item).resolve().is_relative_to(out_dir.resolve()):
            raise OutputError(f"{out_dir}: the site folder holds the input {item}")
    if not out_dir.exists():
        parent = out_dir.parent if str(out_dir.parent) else Path(".")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{out_dir}: cannot create folder {parent}: {exc.strerror}") from None
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{out_dir}: folder {parent} is not writable")
        return False
    if not out_dir.is_dir():
        raise OutputError(f"{out_dir}: exists and is not a folder")
    earlier = (out_dir / MANIFEST).is_file()
    if any(out_dir.iterdir()) and not earlier:
        raise OutputError(f"{out_dir}: a folder that is not an lsgis web site (no {MANIFEST}); "
                          "give a new or empty folder")
    return earlier


def _commit(tmp: Path, out_dir: Path) -> None:
    """Move the finished site into place; an earlier one is renamed away first, then removed."""
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.lsgis-{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp-old")
        os.replace(out_dir, old)
    try:
        os.replace(tmp, out_dir)
    except OSError:
        if old is not None:
            os.replace(old, out_dir)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_site(mosaic, gpkg, out_dir, images=None, thumbnails=True, title=None, show_footprints=True,
               progress=None, overwrite=True) -> WebResult:
    """Write a static web viewer of a mosaic and its survey GeoPackage into a folder.

    Parameters
    ----------
    mosaic : path-like
        The mosaic COG (``lsgis cog``): tiled, with overviews, in a projected CRS.
    gpkg : path-like
        Its GeoPackage (``lsgis cog --gpkg`` or ``lsgis footprints``): the
        ``footprints`` layer, and ``track`` when present.
    out_dir : path-like
        The site folder: new, empty, or an earlier site (which is replaced,
        unless ``overwrite`` is False); any other folder is refused.
    images : path-like, optional
        Folder the footprints' image paths are relative to (the navigation
        file's), or that holds the images by name; default the GeoPackage's
        folder. Frames whose image is not found get no thumbnail.
    thumbnails : bool
        Write ``thumbs/<index>.jpg`` for the frames whose image is found.
    title : str, optional
        The page's title; default the mosaic's file name.
    show_footprints : bool
        Whether the footprints layer is on when the page opens.
    progress : callable, optional
        ``progress(fraction, message)``.

    Returns
    -------
    WebResult

    Raises
    ------
    InputError
        The mosaic is not a tiled GeoTIFF with overviews, the GeoPackage has
        no lsgis footprints layer or another CRS than the mosaic, or
        ``images`` was given and holds none of the frames.
    OutputError
        ``out_dir`` is a folder other than an lsgis site, or cannot be written.
    """
    mosaic, gpkg, out_dir = Path(mosaic), Path(gpkg), Path(out_dir)
    stages = Stages(progress, {"read": 1, "mosaic": 4, "thumbnails": 4, "page": 1})
    info = _check_mosaic(mosaic)
    if not gpkg.is_file():
        raise InputError(gpkg, "no such GeoPackage")
    layer_info = _open_footprints(gpkg, "footprints")
    if layer_info["crs"] and not _same_crs(layer_info["crs"], info["crs"].to_wkt()):
        raise InputError(gpkg, f"footprints are in {layer_info['crs']}, the mosaic in {crs_name(info['crs'])}")
    if images is not None and not Path(images).is_dir():
        raise InputError(images, "no such images folder")
    replaced = _check_out_dir(out_dir, (mosaic, gpkg, images))
    if replaced and not overwrite:
        raise OutputError(f"{out_dir}: holds an lsgis web site (`overwrite` replaces it)")
    stages.report("read", 0.0, "reading footprints")
    polygons, columns = _read(gpkg, "footprints")
    tracks = np.empty(0, dtype=object)
    if "track" in [name for name, _ in pyogrio.list_layers(gpkg)]:
        _, _, wkb, _ = pyogrio.raw.read(gpkg, layer="track", columns=[])
        tracks = shapely.from_wkb(wkb) if wkb is not None else tracks
    stages.report("read", 1.0)

    crs = info["crs"]
    code = crs_name(crs) if crs.to_epsg() else "LSGIS:SURVEY"
    tmp = out_dir.with_name(f".{out_dir.name}.lsgis-{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        tmp.mkdir()
        for name in ASSET_FILES:
            shutil.copyfile(ASSETS_DIR / name, tmp / name)
        _copy(mosaic, tmp / "mosaic.tif", stages.stage("mosaic"))

        base = Path(images) if images is not None else gpkg.resolve().parent
        thumbs, missing = {}, 0
        n = len(polygons)
        if thumbnails and n:
            (tmp / "thumbs").mkdir()
            found = {int(i): _image_path(str(image), base) for i, image in zip(columns["index"], columns["image"])}
            missing = sum(f is None for f in found.values())
            jobs = {i: f for i, f in found.items() if f is not None}
            # OpenCV decodes and encodes without the GIL: a few threads go that many times faster.
            with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
                done = pool.map(lambda item: write_thumbnail(item[1], tmp / "thumbs" / f"{item[0]}.jpg"),
                                jobs.items())
                for k, _ in enumerate(done):
                    stages.report("thumbnails", (k + 1) / max(len(jobs), 1), "thumbnails")
            thumbs = {i: f"thumbs/{i}.jpg" for i in jobs}
            if images is not None and not thumbs:
                raise InputError(images, f"holds none of the {n} frames' images "
                                         f"(the first is {columns['image'][0]})")
        stages.report("page", 0.0, "writing the page")
        props = [{"index": int(columns["index"][k]), "image": str(columns["image"][k]),
                  "x": round(float(columns["x"][k]), 3), "y": round(float(columns["y"][k]), 3),
                  "altitude": float(columns["altitude"][k]), "heading": float(columns["heading"][k]),
                  "thumb": thumbs.get(int(columns["index"][k]))} for k in range(n)]
        _geojson(tmp / "footprints.geojson", polygons, props, crs)
        _geojson(tmp / "track.geojson", tracks, [{} for _ in tracks], crs)
        x0, y0, x1, y1 = info["bounds"]
        site = {"title": title or mosaic.stem, "mosaic": "mosaic.tif", "footprints": "footprints.geojson",
                "track": "track.geojson", "extent": [x0, y0, x1, y1], "pixel_size": info["pixel_size"],
                "size": [info["width"], info["height"]], "block_size": BLOCK_SIZE,
                "decimals": max(0, math.ceil(-math.log10(info["pixel_size"]))),
                "show_footprints": bool(show_footprints), "frames": n,
                "crs": {"code": code, "name": crs_name(crs) if crs.to_epsg() else crs.to_string(),
                        "proj4": proj4_definition(crs.to_wkt())}}
        (tmp / "index.html").write_text(_page(site), encoding="utf-8")
        files = sorted(p.relative_to(tmp).as_posix() for p in tmp.rglob("*") if p.is_file())
        (tmp / MANIFEST).write_text(json.dumps({"generator": "lsgis web", "site": site, "files": files}, indent=1),
                                    encoding="utf-8")
        size = sum(p.stat().st_size for p in tmp.rglob("*") if p.is_file())
        _commit(tmp, out_dir)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise write_error(out_dir, exc) from None
        raise
    stages.report("page", 1.0)
    return WebResult(site=out_dir, index=out_dir / "index.html", mosaic=out_dir / "mosaic.tif",
                     crs=site["crs"]["name"], frames=n, thumbnails=len(thumbs), missing_images=missing,
                     bytes=size, replaced=replaced, files=files + [MANIFEST])


# ---------------------------------------------------------------------------------------------
# A local server that honours Range (the COG is read by byte ranges).


def _parse_range(header: str, size: int):
    """``(start, stop)`` of a single ``bytes=`` range; None to send the whole file; ValueError if unsatisfiable.

    Several ranges get the whole file (allowed by RFC 9110; geotiff.js asks one at a time).

    Examples
    --------
    >>> _parse_range("bytes=0-99", 1000), _parse_range("bytes=900-", 1000), _parse_range("bytes=-10", 1000)
    ((0, 100), (900, 1000), (990, 1000))
    """
    unit, _, spec = header.partition("=")
    if unit.strip().lower() != "bytes" or "," in spec:
        return None
    first, _, last = spec.strip().partition("-")
    try:
        if not first:
            length = int(last)
            if length <= 0:
                raise ValueError("empty suffix range")
            return (max(size - length, 0), size)
        start = int(first)
        stop = min(int(last) + 1, size) if last else size
    except ValueError:
        if not first and not last:
            return None
        raise
    if start >= size or stop <= start:
        raise ValueError(f"range {spec} outside {size} bytes")
    return (start, stop)


class RangeRequestHandler(http.server.SimpleHTTPRequestHandler):
    """Static files with ``Range: bytes=`` (206 Partial Content) and CORS headers, no logging."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, **MEDIA_TYPES}
    _span = None  # (start, stop) of the range being sent; None: the whole file

    def end_headers(self):
        # A page on another origin may read this site (as an object store's CORS rule allows).
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Expose-Headers", "Content-Range, Content-Length, Accept-Ranges")
        super().end_headers()

    def send_head(self):
        path = self.translate_path(self.path)
        if os.path.isdir(path) or "Range" not in self.headers:
            self._span = None
            return super().send_head()
        try:
            f = open(path, "rb")
        except OSError:
            self.send_error(404, "File not found")
            return None
        size = os.fstat(f.fileno()).st_size
        try:
            span = _parse_range(self.headers["Range"], size)
        except ValueError:
            f.close()
            self.send_response(416)
            self.send_header("Content-Range", f"bytes */{size}")
            self.send_header("Content-Length", "0")
            self.end_headers()
            return None
        if span is None:
            f.close()
            self._span = None
            return super().send_head()
        start, stop = span
        self._span = (start, stop)
        f.seek(start)
        self.send_response(206)
        self.send_header("Content-Type", self.guess_type(path))
        self.send_header("Content-Range", f"bytes {start}-{stop - 1}/{size}")
        self.send_header("Content-Length", str(stop - start))
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Last-Modified", email.utils.formatdate(os.fstat(f.fileno()).st_mtime, usegmt=True))
        self.end_headers()
        return f

    def send_response(self, code, message=None):
        super().send_response(code, message)
        if code == 200:
            self.send_header("Accept-Ranges", "bytes")

    def copyfile(self, source, outputfile):
        left = None if self._span is None else self._span[1] - self._span[0]
        while left is None or left > 0:
            chunk = source.read(1 << 16 if left is None else min(1 << 16, left))
            if not chunk:
                break
            # Counted before it is written: a client holding the whole body finds it counted.
            self.server.count(self.path, len(chunk))
            outputfile.write(chunk)
            if left is not None:
                left -= len(chunk)
        self.server.requests.append((self.path.split("?", 1)[0], self._span))

    def log_message(self, format, *args):  # noqa: A002 - http.server's signature
        if self.server.log is not None:
            self.server.log(format % args)


class SiteServer(http.server.ThreadingHTTPServer):
    """Serves one folder on a loopback address; counts the body bytes sent per URL path.

    ``bytes_sent`` maps a URL path (query string dropped) to the bytes sent
    for it, so a test can tell how much of the mosaic a view read;
    ``requests`` lists each file sent as ``(path, (start, stop) or None)``.
    """

    daemon_threads = True

    def __init__(self, folder, host="127.0.0.1", port=0, log=None):
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(folder, "no such site folder")
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            raise OptionError(f"host {host}: lsgis serves on a loopback address only (127.0.0.1)")
        self.folder, self.log = folder, log
        self.bytes_sent, self.requests = {}, []
        self._lock = threading.Lock()
        handler = lambda *a, **k: RangeRequestHandler(*a, directory=str(folder), **k)  # noqa: E731
        try:
            super().__init__((host, int(port)), handler)
        except OSError as exc:
            raise OutputError(f"cannot listen on {host}:{port}: {exc.strerror}") from None

    @property
    def url(self) -> str:
        """The site's address, e.g. ``http://127.0.0.1:8000/``."""
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"

    def count(self, path: str, sent: int) -> None:
        """Add ``sent`` body bytes to ``path``'s count."""
        key = path.split("?", 1)[0]
        with self._lock:
            self.bytes_sent[key] = self.bytes_sent.get(key, 0) + sent

    def reset_counts(self) -> None:
        """Forget the bytes counted so far."""
        with self._lock:
            self.bytes_sent.clear()
            self.requests.clear()


def serve(folder, port=8000, host="127.0.0.1", log=None) -> SiteServer:
    """A :class:`SiteServer` for ``folder``, not yet started: call ``serve_forever()`` (or run it in a thread).

    Parameters
    ----------
    folder : path-like
        A site (:func:`write_site`) or any folder.
    port : int
        0 picks a free port (see ``SiteServer.url``).
    host : str
        A loopback address; any other is refused (:class:`OptionError`).
    log : callable, optional
        Called with each request's log line.
    """
    return SiteServer(folder, host=host, port=port, log=log)


@contextlib.contextmanager
def serving(folder, port=0, log=None):
    """Serve ``folder`` on 127.0.0.1 in a thread for the ``with`` block; yields the :class:`SiteServer`."""
    server = serve(folder, port=port, log=log)
    thread = threading.Thread(target=server.serve_forever, name="lsgis-web", daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def assets_digest(web_dir) -> str:
    """SHA-256 over the viewer's sources in ``web_dir`` (what BUILD.json records the bundle was built from)."""
    digest = hashlib.sha256()
    for name in ("package.json", "package-lock.json", "main.js", "style.css", "build.mjs"):
        digest.update(name.encode() + b"\0" + (Path(web_dir) / name).read_bytes() + b"\0")
    return digest.hexdigest()
