"""GMML, the seed's mosaic blueprint (Appendix A2), in a schema of our own.

The seed describes GMML only in prose: an ``INIT`` field (the mosaic's
origin as the UTM top-left corner, its size, its pixel resolution), then
``NODES`` with each image's file name, homography and camera position, each
node with ``EDGES`` naming the earlier images that overlap it. No public
schema exists, so ``lsgis/io/gmml.xsd`` defines ours (documented in
``docs/gmml.md``). A GMML file written here carries everything
:func:`lsgis.workflows.build_mosaic` needs, so ``mosaic_from_gmml`` rebuilds the
navigation file's mosaic pixel for pixel.

The node homographies are authoritative: an optimised mosaic (the seed's
globally aligned one) is a GMML whose homographies were edited while the
poses kept the raw navigation, and it is the edited homographies that must
place the frames.

Parsing is defensive: no DTD, no entities (a document declaring either is
refused before parsing), no network, a size bound, and validation against the
schema, every error naming the file and the line.
"""

from __future__ import annotations

import functools
import importlib.resources
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from lxml import etree

from lsgis import __version__
from lsgis.core.camera import Camera
from lsgis.core.coverage import survey_grid
from lsgis.core.geometry import apply_homography, frame_footprints, frame_homography, image_corners
from lsgis.core.grid import MosaicGrid
from lsgis.core.navigation import ALTITUDE_RANGE, MAX_COORDINATE, Navigation
from lsgis.core.survey import Survey, prepare_survey
from lsgis.errors import InputError, LsgisWarning, OptionError
from lsgis.io.crs import resolve_crs
from lsgis.io.output import atomic_path, write_error

GMML_VERSION = "1.0"
#: A GMML file larger than this is refused unread (LUSTRE'96's 20,823 nodes are ~25 MB).
MAX_GMML_BYTES = 1 << 30
#: Each element takes at least this many bytes of a file (``<A/>`` plus a
#: newline), so a parsed tree with more elements than size / this did not come
#: from the bytes alone: an expansion the parser should not have done.
MIN_ELEMENT_BYTES = 4
#: Node ids (and the EDGE references to them) are held as 64-bit integers.
MAX_NODE_ID = int(np.iinfo(np.int64).max)
#: Node homographies and poses agree when they differ by less than this (relative).
HOMOGRAPHY_RTOL = 1e-6
SCHEMA_RESOURCE = "gmml.xsd"
_DISTORTION = ("k1", "k2", "p1", "p2", "k3")
_POSE = ("x", "y", "altitude", "heading", "pitch", "roll")


class GmmlError(InputError):
    """A GMML file is unsafe, malformed, invalid against the schema or inconsistent."""


class GmmlWarning(LsgisWarning):
    """A GMML file is usable but not as its writer may have meant (edited homographies, stale INIT)."""


@dataclass
class GmmlDocument:
    """What a GMML file holds, read and checked by :func:`read_gmml`.

    Attributes
    ----------
    nav : Navigation
        One row per node, in file order; ``nav.source`` is the GMML file and
        ``nav.lines`` the lines of the ``NODE`` elements, so errors about a
        frame name the GMML line.
    camera : Camera
    crs : rasterio.crs.CRS
    pixel_size : float
        ``INIT/RESOLUTION``, metres.
    grid : MosaicGrid
        ``INIT``'s origin, size and resolution.
    ids : ndarray of int
        Node ids (the navigation rows they came from).
    H : ndarray, shape (N, 3, 3)
        Node homographies, map -> image (authoritative).
    centres : ndarray, shape (N, 3)
        Node camera positions (easting, northing, altitude).
    edges : list of ndarray
        Per node, the ids of the earlier nodes overlapping it.
    edited : ndarray of bool
        Nodes whose homography differs from the one their pose gives.
    """

    nav: Navigation
    camera: Camera
    crs: object
    pixel_size: float
    grid: MosaicGrid
    ids: np.ndarray
    H: np.ndarray
    centres: np.ndarray
    edges: list
    edited: np.ndarray


@functools.cache
def gmml_schema() -> etree.XMLSchema:
    """The GMML XML Schema shipped in the package (``lsgis/io/gmml.xsd``), parsed once."""
    data = importlib.resources.files("lsgis.io").joinpath(SCHEMA_RESOURCE).read_bytes()
    return etree.XMLSchema(etree.fromstring(data, _safe_parser()))


def _safe_parser() -> etree.XMLParser:
    # Every switch that could make the parser fetch, load or expand something is off.
    return etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, dtd_validation=False,
                           huge_tree=False, remove_comments=True, remove_pis=True)


# ----------------------------------------------------------------------------- writing


def _num(value) -> str:
    # repr round-trips a double exactly, which the pixel-identical rebuild relies on.
    return repr(float(value))


def overlap_edges(footprints) -> tuple:
    """Pairs of overlapping footprints, each with the earlier frame's share of the later.

    Parameters
    ----------
    footprints : ndarray, shape (N, 4, 2)

    Returns
    -------
    (later, earlier, fraction) : ndarray, ndarray, ndarray
        Positions ``later > earlier`` whose footprints share a positive area,
        sorted by ``later`` then ``earlier``; ``fraction`` is the shared area
        over the later footprint's area.

    Examples
    --------
    >>> sq = lambda x: [[x, 0], [x + 2, 0], [x + 2, 2], [x, 2]]
    >>> later, earlier, frac = overlap_edges(np.array([sq(0), sq(1), sq(5)], float))
    >>> later.tolist(), earlier.tolist(), frac.tolist()
    ([1], [0], [0.5])
    """
    polys = shapely.polygons(np.asarray(footprints, dtype=float))
    tree = shapely.STRtree(polys)
    later, earlier = tree.query(polys, predicate="intersects")
    keep = earlier < later
    later, earlier = later[keep], earlier[keep]
    # Touching along an edge "intersects" but shares no area: not an overlap.
    shared = shapely.area(shapely.intersection(polys[later], polys[earlier]))
    area = shapely.area(polys)
    keep = shared > 0
    later, earlier, shared = later[keep], earlier[keep], shared[keep]
    order = np.lexsort((earlier, later))
    later, earlier = later[order], earlier[order]
    return later, earlier, np.clip(shared[order] / area[later], 0.0, 1.0)


def gmml_tree(survey: Survey, crs, grid: MosaicGrid, image_base=".", source=None) -> etree._ElementTree:
    """The GMML document of a survey on a mosaic grid.

    Parameters
    ----------
    survey : Survey
        Its homographies are written as they are (not recomputed), so an
        optimised survey keeps its optimisation.
    crs : rasterio.crs.CRS
    grid : MosaicGrid
    image_base : str
        The folder the image paths are relative to, as written into ``IMAGES``.
    source : str, optional
        The navigation file, recorded for people.
    """
    cam = survey.camera
    root = etree.Element("GMML", version=GMML_VERSION)
    init = etree.SubElement(root, "INIT")
    etree.SubElement(init, "CRS").text = crs.to_string()
    etree.SubElement(init, "ORIGIN", x=_num(grid.x0), y=_num(grid.y0))
    etree.SubElement(init, "SIZE", width=str(grid.width), height=str(grid.height))
    etree.SubElement(init, "RESOLUTION").text = _num(grid.pixel_size)
    camera = etree.SubElement(init, "CAMERA", width=str(cam.width), height=str(cam.height), fx=_num(cam.fx),
                              fy=_num(cam.fy), cx=_num(cam.cx), cy=_num(cam.cy))
    arm = cam.lever_arm
    etree.SubElement(camera, "LEVER_ARM", forward=_num(arm[0]), starboard=_num(arm[1]), down=_num(arm[2]))
    if cam.distortion is not None:
        etree.SubElement(camera, "DISTORTION", **{k: _num(v) for k, v in zip(_DISTORTION, cam.distortion)})
    etree.SubElement(init, "IMAGES", base=str(image_base))
    src = {"software": f"lsgis {__version__}"}
    if source is not None:
        src["navigation"] = str(source)
    etree.SubElement(init, "SOURCE", **src)

    later, earlier, fraction = overlap_edges(survey.footprints)
    starts = np.searchsorted(later, np.arange(len(survey) + 1))
    nav = survey.nav
    nodes = etree.SubElement(root, "NODES")
    for i in range(len(survey)):
        node = etree.SubElement(nodes, "NODE", id=str(int(survey.index[i])), line=str(int(nav.lines[i])))
        etree.SubElement(node, "IMAGE").text = nav.images[i]
        pose = {name: _num(getattr(nav, name)[i]) for name in _POSE}
        if nav.time is not None:
            pose["time"] = _num(nav.time[i])
        etree.SubElement(node, "POSE", **pose)
        c = survey.centres[i]
        etree.SubElement(node, "CAMERA_POSITION", x=_num(c[0]), y=_num(c[1]), altitude=_num(c[2]))
        etree.SubElement(node, "HOMOGRAPHY").text = " ".join(_num(v) for v in survey.H[i].ravel())
        edges = etree.SubElement(node, "EDGES")
        for k in range(starts[i], starts[i + 1]):
            etree.SubElement(edges, "EDGE", node=str(int(survey.index[earlier[k]])), overlap=_num(fraction[k]))
    return etree.ElementTree(root)


def write_gmml(path, survey: Survey, crs, pixel_size=None) -> MosaicGrid:
    """Write a survey's GMML file atomically.

    Parameters
    ----------
    path : path-like
    survey : Survey
    crs : rasterio.crs.CRS
    pixel_size : float, optional
        Metres; default as ``lsgis cog``'s (median ground sampling distance).

    Returns
    -------
    MosaicGrid
        The grid written into ``INIT`` (the one ``lsgis cog`` would use).
    """
    path = Path(path)
    grid = survey_grid(survey, pixel_size)
    nav = survey.nav
    base = nav.base_dir.resolve()
    here = path.resolve().parent
    try:
        # Relative, so that the survey folder can move with its GMML file.
        image_base = os.path.relpath(base, here)
    except ValueError:  # another drive (Windows)
        image_base = str(base)
    tree = gmml_tree(survey, crs, grid, image_base=Path(image_base).as_posix(), source=nav.source)
    with atomic_path(path) as tmp:
        try:
            tree.write(str(tmp), xml_declaration=True, encoding="UTF-8", pretty_print=True)
        except (OSError, etree.SerialisationError) as exc:  # lxml says IO_ENOSPC for a full disk
            raise write_error(path, exc) from None
    return grid


# ----------------------------------------------------------------------------- reading


def _line_of(raw: bytes, offset: int) -> int:
    return raw.count(b"\n", 0, offset) + 1


def parse_gmml(path) -> etree._ElementTree:
    """Parse and schema-validate a GMML file, safely.

    Raises
    ------
    GmmlError
        Naming the file (and the line where known): missing, too large, not
        UTF-8, declaring a DOCTYPE or an ENTITY (refused outright: they are
        what XXE and "billion laughs" attacks are made of), an XML syntax
        error, or a schema violation.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise GmmlError(path, "file not found") from None
    except OSError as exc:
        raise GmmlError(path, f"cannot read: {exc.strerror or exc}") from None
    if size > MAX_GMML_BYTES:
        raise GmmlError(path, f"{size} bytes, more than the {MAX_GMML_BYTES} a GMML file may have")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise GmmlError(path, f"cannot read: {exc.strerror or exc}") from None
    # UTF-16/32 would hide a declaration from the byte scan below; GMML is UTF-8.
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff") or raw[:4] in (b"\x00\x00\xfe\xff", b"\xff\xfe\x00\x00"):
        raise GmmlError(path, "not UTF-8 (GMML files are UTF-8 XML)")
    for word in (b"<!DOCTYPE", b"<!ENTITY"):
        at = raw.find(word)
        if at >= 0:
            raise GmmlError(path, f"declares {word[2:].decode()}: DTDs and entities are refused "
                            "(GMML needs neither, and they carry XXE and entity-expansion attacks)",
                            line=_line_of(raw, at))
    try:
        root = etree.fromstring(raw, _safe_parser())
    except etree.XMLSyntaxError as exc:
        line = exc.lineno or None
        raise GmmlError(path, f"not well-formed XML: {exc.msg}", line=line) from None
    tree = root.getroottree()
    # Belt and braces: whatever slipped past the scan, the parsed tree must have no DTD.
    if tree.docinfo.doctype or tree.docinfo.internalDTD is not None:
        raise GmmlError(path, "declares a DOCTYPE: DTDs and entities are refused")
    if (tree.docinfo.encoding or "UTF-8").upper() not in ("UTF-8", "UTF8", "US-ASCII", "ASCII"):
        raise GmmlError(path, f"encoding {tree.docinfo.encoding}: GMML files are UTF-8")
    count = sum(1 for _ in root.iter())
    if count > len(raw) // MIN_ELEMENT_BYTES + 1:
        raise GmmlError(path, f"{count} elements from {len(raw)} bytes: expanded content is refused")
    entity = next(root.iter(etree.Entity), None)
    if entity is not None:
        raise GmmlError(path, "holds an entity reference: refused", line=entity.sourceline)
    schema = gmml_schema()
    if not schema.validate(tree):
        err = schema.error_log[0]  # the first error, where the trouble starts
        raise GmmlError(path, f"not valid GMML {GMML_VERSION} (lsgis/io/gmml.xsd): {err.message}",
                        line=err.line or None)
    return tree


def _node_number(path, el, name) -> int:
    # The schema's nonNegativeInteger is unbounded; ids are navigation rows, held as int64.
    value = int(el.get(name))
    if value > MAX_NODE_ID:
        raise GmmlError(path, f"{value} is larger than a node id can be ({MAX_NODE_ID})", line=el.sourceline,
                        field=name)
    return value


def _floats(path, el, names, default=None) -> list:
    """The attributes ``names`` of ``el`` as finite numbers (the schema's pattern lets 1e999 through)."""
    values = []
    for name in names:
        value = float(el.get(name, default))
        if not math.isfinite(value):
            raise GmmlError(path, f"{el.get(name)} is not a finite number", line=el.sourceline, field=name)
        values.append(value)
    return values


def _place(path, el, names) -> list:
    """A position's x, y, altitude, ..., finite and within what a survey can have (as in navigation files)."""
    values = _floats(path, el, names)
    low, high = ALTITUDE_RANGE
    for name, value in zip(names, values):
        if (name in ("x", "y") and abs(value) > MAX_COORDINATE) or (name == "altitude" and not low <= value <= high):
            raise GmmlError(path, f"{value:g} is out of range for {name} (|x|, |y| <= {MAX_COORDINATE:g} m, "
                            f"altitude {low:g} to {high:g} m)", line=el.sourceline, field=name)
    return values


def read_gmml(path) -> GmmlDocument:
    """Read a GMML file into a navigation, a camera, a CRS and the node homographies.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    GmmlDocument

    Raises
    ------
    GmmlError
        As :func:`parse_gmml`; also node ids not ascending, an edge to a node
        that is not earlier, a CRS pyproj does not read, or a homography that
        is singular or sees the horizon.

    Warns
    -----
    GmmlWarning
        When some homographies differ from their poses by more than
        :data:`HOMOGRAPHY_RTOL`: those nodes are placed by their homography.
    """
    path = Path(path)
    root = parse_gmml(path).getroot()
    init = root.find("INIT")
    crs_el = init.find("CRS")
    try:
        crs = resolve_crs(crs_el.text.strip())
    except OptionError as exc:
        raise GmmlError(path, exc.reason, line=crs_el.sourceline, field="CRS") from None
    cam_el = init.find("CAMERA")
    arm = init.find("CAMERA/LEVER_ARM")
    dist = init.find("CAMERA/DISTORTION")
    try:
        camera = Camera(int(cam_el.get("width")), int(cam_el.get("height")), float(cam_el.get("fx")),
                        float(cam_el.get("fy")), float(cam_el.get("cx")), float(cam_el.get("cy")),
                        lever_arm=tuple(_floats(path, arm, ("forward", "starboard", "down"))),
                        distortion=None if dist is None else tuple(_floats(path, dist, _DISTORTION, "0")),
                        source=str(path))
    except InputError as exc:
        raise GmmlError(path, exc.reason, line=cam_el.sourceline, field=exc.field) from None
    origin = init.find("ORIGIN")
    size = init.find("SIZE")
    resolution = init.find("RESOLUTION")
    pixel_size = float(resolution.text)
    if not math.isfinite(pixel_size):
        raise GmmlError(path, f"{resolution.text.strip()} is not a finite number", line=resolution.sourceline,
                        field="RESOLUTION")
    x0, y0 = _floats(path, origin, ("x", "y"))
    grid = MosaicGrid(x0, y0, pixel_size, int(size.get("width")), int(size.get("height")))
    base = Path(init.find("IMAGES").get("base") or ".")
    base_dir = base if base.is_absolute() else path.parent / base

    nodes = root.findall("NODES/NODE")
    n = len(nodes)
    ids = np.empty(n, np.int64)
    lines = np.empty(n, np.int64)
    poses = np.empty((n, 6))
    times = []
    centres = np.empty((n, 3))
    H = np.empty((n, 3, 3))
    images, edges = [], []
    for k, node in enumerate(nodes):
        ids[k] = _node_number(path, node, "id")
        lines[k] = node.sourceline
        if k and ids[k] <= ids[k - 1]:
            raise GmmlError(path, f"node id {ids[k]} after {ids[k - 1]}: ids must ascend (navigation order)",
                            line=node.sourceline, field="id")
        images.append(node.findtext("IMAGE"))
        pose = node.find("POSE")
        poses[k] = _place(path, pose, _POSE)
        times.append(None if pose.get("time") is None else _floats(path, pose, ("time",))[0])
        centres[k] = _place(path, node.find("CAMERA_POSITION"), ("x", "y", "altitude"))
        H[k] = np.array(node.findtext("HOMOGRAPHY").split(), dtype=float).reshape(3, 3)
        refs = np.array([_node_number(path, e, "node") for e in node.iterfind("EDGES/EDGE")], dtype=np.int64)
        if len(refs) and refs.max() >= ids[k]:
            bad = next(e for e in node.iterfind("EDGES/EDGE") if int(e.get("node")) >= ids[k])
            raise GmmlError(path, f"edge to node {bad.get('node')}, not earlier than node {ids[k]} "
                            "(EDGES name earlier overlapping nodes)", line=bad.sourceline, field="node")
        edges.append(refs)
    have_time = [t is not None for t in times]
    if any(have_time) and not all(have_time):
        k = have_time.index(False)
        raise GmmlError(path, "time is given on some nodes but not this one", line=int(lines[k]), field="time")
    nav = Navigation(images, poses[:, 0].copy(), poses[:, 1].copy(), poses[:, 2].copy(), poses[:, 3].copy(),
                     poses[:, 4].copy(), poses[:, 5].copy(), lines,
                     np.array(times, dtype=float) if all(have_time) else None, str(path), False, base_dir)
    _check_homographies(path, camera, H, lines)
    edited = _edited(camera, nav, H)
    if edited.any():
        k = int(np.flatnonzero(edited)[0])
        warnings.warn(f"{path}: {int(edited.sum())} of {n} node homographies differ from their poses "
                      f"(first at line {lines[k]}): an optimised mosaic? The GMML homographies are used",
                      GmmlWarning, stacklevel=2)
    return GmmlDocument(nav, camera, crs, pixel_size, grid, ids, H, centres, edges, edited)


def _check_homographies(path, camera, H, lines):
    """Every homography must be invertible and put all four image corners on the seafloor."""
    det = np.linalg.det(H)
    bad = ~np.isfinite(det) | (np.abs(det) <= 1e-300)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise GmmlError(path, "singular homography", line=int(lines[k]), field="HOMOGRAPHY")
    corners = np.column_stack([image_corners(camera), np.ones(4)])
    w = np.einsum("nij,pj->npi", np.linalg.inv(H), corners)[..., 2]
    # All four corners' rays must meet the seafloor on the same side: a sign
    # change means the view crosses the horizon (spec: invalid frames).
    same = np.all(w > 0, axis=1) | np.all(w < 0, axis=1)
    fp = apply_homography(np.linalg.inv(H), image_corners(camera))
    valid = same & np.all(np.isfinite(fp), axis=(1, 2)) & shapely.is_valid(shapely.polygons(fp))
    if not valid.all():
        k = int(np.flatnonzero(~valid)[0])
        raise GmmlError(path, "homography sees the horizon or folds the frame (image corners do not "
                        "map to a simple quadrilateral on the seafloor)", line=int(lines[k]), field="HOMOGRAPHY")


def _edited(camera, nav, H) -> np.ndarray:
    """Nodes whose homography is not the one their pose gives, to :data:`HOMOGRAPHY_RTOL`."""
    posed = frame_homography(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    # In UTM coordinates H's entries span ten orders of magnitude (the
    # translation dwarfs the scale), so compare them on map axes moved to the
    # navigation point: there every entry is of the order of pixels per metre
    # or pixels, and 1e-6 relative is a millionth of the image.
    T = np.zeros((len(H), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = T[:, 2, 2] = 1.0
    T[:, 0, 2], T[:, 1, 2] = nav.x, nav.y
    # Homographies are defined up to scale (and sign): compare them divided by
    # the same entry, the pose homography's largest.
    a, b = (H @ T).reshape(len(H), 9), (posed @ T).reshape(len(H), 9)
    big = np.abs(b).argmax(1)[:, None]
    a = a / np.take_along_axis(a, big, 1)
    b = b / np.take_along_axis(b, big, 1)
    return np.linalg.norm(a - b, axis=1) > HOMOGRAPHY_RTOL * np.linalg.norm(b, axis=1)


def survey_from_gmml(path, skip_bad_frames=False):
    """``(crs, survey, document)`` from a GMML file, placed by the GMML's homographies.

    The survey is made by :func:`lsgis.core.survey.prepare_survey` from the nodes'
    poses (which checks image files and horizons), then given the nodes'
    homographies, the footprints they imply and the nodes' camera positions.
    """
    doc = read_gmml(path)
    survey = prepare_survey(doc.nav, doc.camera, skip_bad_frames=skip_bad_frames)
    keep = survey.index  # positions into the document that survived the checks
    H = doc.H[keep]
    survey = Survey(survey.nav, survey.camera, doc.ids[keep], H, frame_footprints(doc.camera, H),
                    doc.centres[keep], [(int(doc.ids[i]), msg) for i, msg in survey.skipped])
    return doc.crs, survey, doc


