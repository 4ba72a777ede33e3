"""Which mocap marker is which module (and foot): the marker map, and dense marker arrays.

One marker sits on each module's centre. Its NatNet labeled-marker id depends on how Motive (or
the simulated OptiTrack) labels it, so the map is resolved in this order, first match wins:

1. an explicit map given by the caller (`--markers ID1,ID2,...`, module 1 first, or the words
   `plain` / `rigid`);
2. the trial metadata: `marker_ids` (JSON list, module 1 first) and optionally
   `foot_marker_ids` (JSON list of [left, right] per module);
3. automatically from the ids in the file:
   - *rigid*: one rigid body (asset) per module, NatNet id = model_id << 16 | member — module i is
     model i, member 1 its centre marker. Foot markers, when present for every module: members 2
     and 3 of model i (left, right), or else one-marker bodies n + 2i − 1 (left) and n + 2i
     (right), which is how the simulated OptiTrack (`sim_backend.markers`) numbers them.
   - *plain*: ids 1..n are modules 1..n (a plain labeled-marker set).
   Anything else is a DataError that lists the ids seen and shows the `--markers` fix.

Occluded markers (NatNet's occluded flag) count as missing.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from robot_ctl.analysis.decode import MocapFrames
from robot_ctl.errors import DataError, UsageError

RIGID_SHIFT = 16
CHUNK_FRAMES = 16384  # mocap frames scattered at a time (bounds the temporaries)
CENTRE_MEMBER = 1
LEFT_FOOT_MEMBER = 2
RIGHT_FOOT_MEMBER = 3
MAP_FIX = (
    "pass --markers ID1,ID2,...,IDn (the NatNet marker id on module 1, 2, ... from the head), "
    "or --markers plain (ids 1..n) or --markers rigid (rigid body i = module i)"
)


@dataclass(frozen=True)
class MarkerMap:
    """Marker ids of module 1..n (`modules`) and, optionally, of their (left, right) feet."""

    modules: tuple[int, ...]
    feet: tuple[tuple[int, int], ...] | None
    source: str

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON view."""
        return {
            "modules": list(self.modules),
            "feet": [list(pair) for pair in self.feet] if self.feet else None,
            "source": self.source,
        }


def _distinct(values: np.ndarray) -> np.ndarray:
    """Sorted distinct values of an int array (sort-based: faster than np.unique's hashing)."""
    if values.size == 0:
        return values
    ordered = np.sort(values)
    return ordered[np.concatenate(([True], ordered[1:] != ordered[:-1]))]


def rigid_id(module: int, member: int = CENTRE_MEMBER) -> int:
    """The NatNet id of member `member` of rigid body `module`: module << 16 | member."""
    return (int(module) << RIGID_SHIFT) | int(member)


def _rigid_map(n: int, seen: set[int], source: str) -> MarkerMap:
    modules = tuple(rigid_id(i) for i in range(1, n + 1))
    members = tuple(
        (rigid_id(i, LEFT_FOOT_MEMBER), rigid_id(i, RIGHT_FOOT_MEMBER)) for i in range(1, n + 1)
    )
    bodies = tuple((rigid_id(n + 2 * i - 1), rigid_id(n + 2 * i)) for i in range(1, n + 1))
    for feet in (members, bodies):
        if all(a in seen and b in seen for a, b in feet):
            return MarkerMap(modules, feet, source)
    return MarkerMap(modules, None, source)


def parse_markers(text: str, n_hint: int | None = None) -> MarkerMap | str:
    """`--markers TEXT`: "plain" or "rigid", or ids head first ("65537,131073,…") as a
    `MarkerMap` (`n_hint`: the modules it must name, when known). UsageError for anything else."""
    word = text.strip().lower()
    if word in ("plain", "rigid"):
        return word
    example = "e.g. --markers 65537,131073,196609 or --markers plain"
    try:
        ids = tuple(int(part) for part in word.split(",") if part.strip())
    except ValueError:
        raise UsageError(f"--markers {text!r}: not a list of marker ids", example) from None
    if any(not -(2**31) <= i < 2**31 for i in ids):  # NatNet marker ids are int32
        raise UsageError(
            f"--markers {text!r}: marker ids are 32-bit (NatNet), -2147483648..2147483647", example
        )
    if not ids or len(set(ids)) != len(ids) or (n_hint is not None and len(ids) != n_hint):
        raise UsageError(
            f"--markers {text!r}: need one distinct id per module, head first", example
        )
    return MarkerMap(ids, None, "--markers")


def resolve_marker_map(
    frames: MocapFrames,
    n: int,
    metadata: Mapping[str, str],
    override: MarkerMap | str | None = None,
) -> MarkerMap:
    """The marker map for a trial of `n` modules (see the module docstring for the rules)."""
    seen = {int(v) for v in _distinct(frames.ids).tolist()}
    if isinstance(override, str):  # the Python API's `markers="ID1,…"` as the CLI's flag
        override = parse_markers(override)
    if isinstance(override, MarkerMap):
        if len(override.modules) != n or (override.feet is not None and len(override.feet) != n):
            # The map is the caller's (--markers), not the file's: a usage error (exit 2).
            raise UsageError(
                f"{override.source}: the marker map names {len(override.modules)} modules but "
                f"the trial's robot has {n}",
                MAP_FIX,
            )
        return override
    if override == "rigid":
        return _rigid_map(n, seen, "--markers rigid")
    if override == "plain":
        return MarkerMap(tuple(range(1, n + 1)), None, "--markers plain")
    from_meta = _metadata_map(metadata, n)
    if from_meta is not None:
        return from_meta
    if not seen:
        raise DataError(
            "the trial has no labeled mocap markers at all",
            "check that Motive streamed labeled markers (one per module) during the recording",
        )
    rigid_modules = {i >> RIGID_SHIFT for i in seen if i >> RIGID_SHIFT}
    if rigid_modules and len(rigid_modules & set(range(1, n + 1))) >= 2:
        return _rigid_map(n, seen, "auto: rigid body i = module i")
    if len(seen & set(range(1, n + 1))) >= 2:
        return MarkerMap(tuple(range(1, n + 1)), None, "auto: marker id i = module i")
    shown = ", ".join(str(i) for i in sorted(seen)[:20])
    raise DataError(
        f"cannot tell which mocap marker is which module: ids seen are {shown}", MAP_FIX
    )


def _metadata_map(metadata: Mapping[str, str], n: int) -> MarkerMap | None:
    text = metadata.get("marker_ids")
    if not text:
        return None
    try:
        ids = tuple(int(v) for v in json.loads(text))
        feet_text = metadata.get("foot_marker_ids")
        feet = tuple((int(a), int(b)) for a, b in json.loads(feet_text)) if feet_text else None
    except (ValueError, TypeError) as err:
        raise DataError(
            f"trial metadata marker_ids / foot_marker_ids is not a JSON list of ids: {err}",
            MAP_FIX,
        ) from None
    if len(ids) != n or (feet is not None and len(feet) != n):
        raise DataError(
            f"trial metadata marker_ids has {len(ids)} entries for {n} modules", MAP_FIX
        )
    return MarkerMap(ids, feet, "trial metadata")


@dataclass(frozen=True)
class DenseMarkers:
    """Marker positions per frame: modules (F, n, 3) and feet (F, n, 2, 3) or None, NaN = missing.

    occluded: marker samples dropped for the occluded flag; duplicates: samples of an id seen
    twice in one frame (the last one kept); unknown: samples of ids the map does not name.
    """

    modules: np.ndarray
    feet: np.ndarray | None
    occluded: int
    duplicates: int
    unknown: int


def dense_markers(
    frames: MocapFrames, marker_map: MarkerMap, chunk_frames: int | None = CHUNK_FRAMES
) -> DenseMarkers:
    """Scatter the flattened markers of `frames` into dense arrays by the marker map,
    `chunk_frames` frames at a time (None: all at once; the same arrays either way)."""
    f = len(frames)
    n = len(marker_map.modules)
    wanted = list(marker_map.modules)
    if marker_map.feet:
        wanted += [i for pair in marker_map.feet for i in pair]
    wanted_ids = np.asarray(wanted, dtype=np.int64)
    order = np.argsort(wanted_ids)
    sorted_ids = wanted_ids[order]
    # float32, as NatNet sends them (exact; half the memory of a long trial's largest array).
    all_points = np.full((f, len(wanted), 3), np.nan, dtype=np.float32)
    first = np.concatenate(([0], np.cumsum(frames.counts)))  # each frame's first marker row
    step = max(int(chunk_frames), 1) if chunk_frames else max(f, 1)
    occluded = duplicates = unknown = 0
    for start in range(0, f, step):
        stop = min(start + step, f)
        markers = slice(int(first[start]), int(first[stop]))
        ids = frames.ids[markers]
        slot_sorted = np.clip(np.searchsorted(sorted_ids, ids), 0, sorted_ids.size - 1)
        known = sorted_ids[slot_sorted] == ids
        slot = order[slot_sorted]
        flagged = frames.occluded[markers]
        visible = known & ~flagged
        frame = np.repeat(np.arange(start, stop), frames.counts[start:stop])
        rows, cols = frame[visible], slot[visible]
        all_points[rows, cols] = frames.pos[markers][visible]
        # Within a frame only (chunks hold whole frames): counted per chunk as over all of them.
        flat = rows * len(wanted) + cols
        duplicates += int(flat.size - _distinct(flat).size)
        occluded += int((known & flagged).sum())
        unknown += int((~known).sum())
    modules = all_points[:, :n]
    feet = all_points[:, n:].reshape(f, n, 2, 3) if marker_map.feet else None
    return DenseMarkers(modules, feet, occluded=occluded, duplicates=duplicates, unknown=unknown)
