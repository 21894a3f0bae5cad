"""Opening a layer of a vector file (pyogrio), with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import pyogrio
import pyogrio.errors

from lsgis.errors import InputError


def resolve_layer(path, layer: str | None = None, what: str = "a vector file") -> str:
    """The layer to read from ``path``: ``layer`` if it exists, or the only one.

    Raises
    ------
    InputError
        The file is missing or not readable as ``what``, the layer does not
        exist, or ``layer`` is None and the file holds other than one layer.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "not found")
    try:
        layers = [name for name, _ in pyogrio.list_layers(path)]
    except pyogrio.errors.DataSourceError as exc:
        raise InputError(path, f"not {what} GDAL can read: {exc}") from None
    if layer is None:
        if len(layers) != 1:
            raise InputError(path, f"{len(layers)} layers: name one as {path}:LAYER "
                             f"(layers: {', '.join(layers) or 'none'})")
        return layers[0]
    if layer not in layers:
        raise InputError(path, f"no layer '{layer}' (layers: {', '.join(layers) or 'none'})")
    return layer
