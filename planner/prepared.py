"""Geometry indexes safe to query from several threads: prepared geometries per thread, and
R-trees built before they are shared.

GEOS builds a prepared geometry's indexes lazily, at its first predicates, and that is not
thread-safe (libgeos/geos#825, open): a prepared building polygon queried by two threads at
once crashed the service with a segmentation fault (``shapely.relate_pattern`` on the
buildings in a planning worker thread while other threads queried the same scene; the
benchmarks' Munich runs died without a word twice before a fault handler named it). The
service plans, samples realized coverage and schedules reliefs in worker threads over one
scene, and its event loop asks the same scene where a camera should look, so a geometry
shared between them is never prepared in place: each thread queries its own prepared copy
(:class:`PerThread`, :func:`prepared_copy`). A GEOS STRtree also builds its tree at its first
query; :func:`built_tree` queries it once where it is made, so that later queries only read.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar, cast

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry.base import BaseGeometry

__all__ = ["PerThread", "built_tree", "prepared_copies", "prepared_copy"]

T = TypeVar("T")
G = TypeVar("G", bound=BaseGeometry)


class PerThread(Generic[T]):
    """``make()``'s value, made once in each thread that asks for it (:meth:`get`)."""

    def __init__(self, make: Callable[[], T]) -> None:
        self._make = make
        self._local = threading.local()

    def get(self) -> T:
        try:
            return cast(T, self._local.value)
        except AttributeError:
            value = self._make()
            self._local.value = value
            return value


def prepared_copy(geometry: G) -> G:
    """A prepared copy of ``geometry`` (:func:`prepared_copies`)."""
    return cast(G, prepared_copies([geometry])[0])


def prepared_copies(geometries: Sequence[BaseGeometry]) -> npt.NDArray[np.object_]:
    """``(n,)`` prepared copies of ``geometries``, in order (exact: through WKB); the
    originals stay unprepared, so they can be shared."""
    arr = np.empty(len(geometries), dtype=object)
    arr[:] = list(geometries)
    out = np.asarray(shapely.from_wkb(shapely.to_wkb(arr)), dtype=object)
    shapely.prepare(out)
    return out


def built_tree(geometries: npt.ArrayLike) -> shapely.STRtree:
    """An STRtree of ``geometries``, its tree built (by one query) before anyone shares it."""
    tree = shapely.STRtree(geometries)
    tree.query(shapely.Point(0.0, 0.0))
    return tree
