"""WGS84 <-> local NED metres about a mission origin: the one place that converts.

An azimuthal equidistant projection centred on the origin keeps distances
from it exact and is accurate to centimetres over the tens of kilometres a
mission spans. Local x is north, y is east (MAVLink LOCAL_NED).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from pyproj import CRS, Transformer

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LocalFrame:
    lat0: float
    lon0: float
    _to_local: Transformer = field(init=False, repr=False, compare=False)
    _to_geo: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat0 < 90.0 and -180.0 <= self.lon0 <= 180.0):
            raise ValueError(f"origin ({self.lat0}, {self.lon0}) is not a valid lat/lon")
        # fixed point (PROJ strings take no exponent such as 1e-09); PROJ reads the
        # origin to about 1e-8 deg, a millimetre
        aeqd = CRS.from_proj4(f"+proj=aeqd +lat_0={self.lat0:.12f} +lon_0={self.lon0:.12f} +datum=WGS84 +units=m")
        wgs84 = CRS.from_epsg(4326)
        object.__setattr__(self, "_to_local", Transformer.from_crs(wgs84, aeqd, always_xy=True))
        object.__setattr__(self, "_to_geo", Transformer.from_crs(aeqd, wgs84, always_xy=True))

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        """(lat, lon) degrees -> (north, east) metres."""
        east, north = self._to_local.transform(lon, lat)
        return float(north), float(east)

    def to_geo(self, north: float, east: float) -> tuple[float, float]:
        """(north, east) metres -> (lat, lon) degrees."""
        lon, lat = self._to_geo.transform(east, north)
        return float(lat), float(lon)

    def to_geo_many(self, north: FloatArray, east: FloatArray) -> tuple[FloatArray, FloatArray]:
        lon, lat = self._to_geo.transform(np.asarray(east), np.asarray(north))
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)

    def to_local_many(self, lat: FloatArray, lon: FloatArray) -> tuple[FloatArray, FloatArray]:
        east, north = self._to_local.transform(np.asarray(lon), np.asarray(lat))
        return np.asarray(north, dtype=np.float64), np.asarray(east, dtype=np.float64)
