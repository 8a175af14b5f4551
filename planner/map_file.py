"""Maps in ROS map_server's format: a YAML file and a PGM or PNG image.

The YAML file (map_server's keys; others are ignored)::

    image: room.pgm            # required; relative to the YAML file's folder
    resolution: 0.05           # required [m per cell]
    origin: [-1.0, -2.0, 0.0]  # required: pose [x, y, yaw] of the image's lower-left pixel
    occupied_thresh: 0.65      # default 0.65
    free_thresh: 0.25          # default 0.25
    negate: 0                  # default 0
    mode: trinary              # trinary (default), scale or raw

Each pixel becomes one cell as map_server reads it.  Its shade is the mean of its colour
channels (0..255); ``p = (255 - shade) / 255`` is its occupancy (``shade / 255`` with
``negate``), so black is occupied and white free.  ``trinary``: ``p > occupied_thresh`` is
occupied (100), ``p < free_thresh`` free (0), anything else unknown (-1).  ``scale``: the
same, but a pixel that is not fully opaque is unknown and one between the thresholds gets
``round(100 (p - free_thresh) / (occupied_thresh - free_thresh))``.  ``raw``: the shade
itself is the cell value when it is at most 100, unknown otherwise.  Row 0 of the image is
the TOP of the map: it becomes the grid's last row (:mod:`planner.occupancy`).

:func:`load_map` is the one function here that reads files (:func:`save_map` the one that
writes them: a trinary PGM and its YAML, for generated worlds) (the YAML and its image, with
ruamel.yaml and Pillow, imported when it is called); :func:`parse_map_yaml` and
:func:`grid_from_pixels` are pure.  Every problem is a :class:`~planner.errors.MapError`
naming the field (``image``, ``resolution``, ``origin``, ``occupied_thresh``,
``free_thresh``, ``negate``, ``mode``, ``yaml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MapError
from .occupancy import UNKNOWN_VALUE, OccupancyGrid, check_size

MODES = ("trinary", "scale", "raw")
MAX_YAML_BYTES = 1 << 20

__all__ = ["MODES", "MapFile", "grid_from_pixels", "load_map", "parse_map_yaml", "save_map"]


@dataclass(frozen=True)
class MapFile:
    """The validated keys of a map YAML file."""

    image: str
    resolution: float
    origin: tuple[float, float, float]
    occupied_thresh: float = 0.65
    free_thresh: float = 0.25
    negate: bool = False
    mode: str = "trinary"


def _number(doc: dict[str, Any], key: str, default: float | None = None) -> float:
    if key not in doc:
        if default is None:
            raise MapError(f"the map file has no '{key}'", field=key)
        return default
    value = doc[key]
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    try:
        ok = ok and math.isfinite(value)
    except OverflowError:
        ok = False
    if not ok:
        raise MapError(f"{key} must be a finite number, got {value!r}", field=key)
    return float(value)


def parse_map_yaml(doc: Any) -> MapFile:
    """The keys of a decoded map YAML document, checked (the image is not read)."""
    if not isinstance(doc, dict):
        raise MapError(f"a map YAML file must be a mapping of map_server's keys, got "
                       f"{type(doc).__name__}", field="yaml")
    image = doc.get("image")
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"image must be the image file's name, got {image!r}", field="image")
    resolution = _number(doc, "resolution")
    origin = doc.get("origin")
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise MapError(f"origin must be [x, y, yaw], got {origin!r}", field="origin")
    occ = _number(doc, "occupied_thresh", 0.65)
    free = _number(doc, "free_thresh", 0.25)
    for key, value in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise MapError(f"{key} must be in [0, 1], got {value!r}", field=key)
    if not occ > free:
        raise MapError(f"occupied_thresh ({occ:g}) must be above free_thresh ({free:g})",
                       field="occupied_thresh")
    negate = doc.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):  # True/False are 1/0
        raise MapError(f"negate must be 0 or 1, got {negate!r}", field="negate")
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise MapError(f"mode must be one of {', '.join(MODES)}, got {mode!r}", field="mode")
    # The origin's own checks (finite, within the workspace) are the grid's.
    return MapFile(image.strip(), resolution, tuple(origin), occ, free, bool(negate), mode)


def grid_from_pixels(shade: np.ndarray, alpha: np.ndarray | None, spec: MapFile
                     ) -> OccupancyGrid:
    """The grid of an image given as its shades (rows x columns, 0..255, row 0 the top of
    the map) and its alpha channel (None: opaque), read as ``spec`` says."""
    shade = np.asarray(shade, dtype=float)
    if shade.ndim != 2:
        raise MapError("image must be a 2-D picture", field="image")
    check_size(int(shade.shape[1]), int(shade.shape[0]),
               fields=("image width", "image height"))
    if spec.mode == "raw":
        values = np.where(shade <= 100.0, np.rint(shade), UNKNOWN_VALUE)
    else:
        p = shade / 255.0 if spec.negate else (255.0 - shade) / 255.0
        values = np.full(shade.shape, float(UNKNOWN_VALUE))
        values[p > spec.occupied_thresh] = 100.0
        values[p < spec.free_thresh] = 0.0
        if spec.mode == "scale":
            between = (p >= spec.free_thresh) & (p <= spec.occupied_thresh)
            span = spec.occupied_thresh - spec.free_thresh
            values[between] = np.rint(100.0 * (p[between] - spec.free_thresh) / span)
            if alpha is not None:
                values[np.asarray(alpha) < 255] = UNKNOWN_VALUE
    # Image row 0 is the top of the map; the grid's row 0 is its bottom.
    return OccupancyGrid(spec.resolution, spec.origin, values[::-1].astype(np.int8))


def load_map(path: str | Path) -> OccupancyGrid:
    """Read a map_server YAML file and its image (the one function of the core that reads
    files; ruamel.yaml and Pillow are imported here)."""
    from PIL import Image, UnidentifiedImageError
    from ruamel.yaml import YAML, YAMLError

    file = Path(path)
    try:
        if file.stat().st_size > MAX_YAML_BYTES:
            raise MapError(f"map file {file} is larger than {MAX_YAML_BYTES} bytes: not a "
                           "map_server YAML file", field="yaml")
        text = file.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(f"cannot read map file {file}: {exc.strerror or exc}",
                       field="yaml") from exc
    except ValueError as exc:  # not UTF-8, or a NUL byte in the path
        raise MapError(f"cannot read map file {str(file)!r}: {exc}", field="yaml") from exc
    try:
        doc = YAML(typ="safe", pure=True).load(text)
    except (YAMLError, ValueError) as exc:
        raise MapError(f"map file {file} is not valid YAML: {exc}", field="yaml") from exc
    spec = parse_map_yaml(doc)
    image = Path(spec.image)
    if not image.is_absolute():
        image = file.parent / image
    try:
        with Image.open(image) as im:
            w, h = im.size
            check_size(w, h, fields=("image width", "image height"))
            im.load()
            alpha = None
            if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
                alpha = np.asarray(im.convert("RGBA"))[:, :, 3]
            rgb = np.asarray(im.convert("RGB"), dtype=float)
    except MapError:
        raise
    except FileNotFoundError as exc:
        hint = ""
        if spec.image.startswith("~"):  # (map_saver writes the path it was given: ~/map)
            hint = (" (a relative image is read from the YAML file's folder, as map_server "
                    "reads it: '~' is not expanded)")
        raise MapError(f"image {spec.image!r} not found: no file {image.absolute()}{hint}",
                       field="image") from exc
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        raise MapError(f"image {image} is not a readable image: {exc}", field="image") from exc
    return grid_from_pixels(rgb.mean(axis=2), alpha, spec)


def save_map(grid: OccupancyGrid, path: str | Path) -> Path:
    """Write ``grid`` as a map_server map: ``path`` (YAML) and a PGM beside it (trinary:
    occupied black, free white, unknown grey 205, as map_saver writes them), so that
    :func:`load_map` reads the same cells back (occupied and free; unknown stays unknown)."""
    yaml_path = Path(path)
    pgm = yaml_path.with_suffix(".pgm")
    shade = np.full(grid.data.shape, 205, dtype=np.uint8)
    shade[grid.free] = 254
    shade[grid.occupied] = 0
    h, w = shade.shape
    # Image row 0 is the top of the map: the grid's last row.
    pgm.write_bytes(f"P5\n{w} {h}\n255\n".encode() + shade[::-1].tobytes())
    x, y, yaw = grid.origin
    yaml_path.write_text(f"image: {pgm.name}\nresolution: {grid.resolution!r}\n"
                         f"origin: [{x!r}, {y!r}, {yaw!r}]\nnegate: 0\n"
                         "occupied_thresh: 0.65\nfree_thresh: 0.25\n", encoding="utf-8")
    return yaml_path
