"""Open a vehicle from its URL: ``sim[:BATTERY]``, ``mavlink:<connection string>`` or
``tello:<ip>``.

``sim:resets`` and ``sim:drains`` are the in-process simulator with the battery of ArduPilot
SITL (it only drains, but its estimate can be reset) and of a real Tello (it only drains and
refuses resets); plain ``sim`` charges on charger pads."""

from __future__ import annotations

from links.options import BATTERY_MODES, VehicleOptions
from links.vehicle import BadVehicleUrl, Vehicle

__all__ = ["open_vehicle"]


def open_vehicle(url: str, options: VehicleOptions | None = None) -> Vehicle:
    """A not-yet-connected vehicle for ``url``; call ``await vehicle.connect()`` next."""
    opts = options or VehicleOptions()
    scheme, _, rest = url.partition(":")
    if scheme == "sim" and (not rest or rest in BATTERY_MODES):
        from dataclasses import replace

        from links.sim import SimVehicle

        return SimVehicle(replace(opts, battery=rest) if rest else opts)
    if scheme == "mavlink" and rest:
        from links.mavlink import MavlinkVehicle

        return MavlinkVehicle(rest, opts)
    if scheme == "tello":
        from links.tello import TelloVehicle

        return TelloVehicle(rest or "192.168.10.1", opts)
    msg = (
        f"vehicle URL {url!r} is not one of 'sim', 'sim:{'|'.join(BATTERY_MODES)}', "
        "'mavlink:<connection string>' or 'tello:<ip>'"
    )
    raise BadVehicleUrl(msg)
