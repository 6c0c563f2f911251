"""ODrive's own CANSimple DBCs, as shipped in the odrive-can package (the upstream
other end of the ODrive tests), loaded once by cantools."""

from __future__ import annotations

import importlib.resources
from typing import Any

import cantools
from drive_bench import profile_table, profile_with

from loader_rt.odrive.protocol import Firmware

DBC_FILES = {Firmware.V0_6: "odrive-cansimple-0.6.10.dbc",
             Firmware.V0_5: "odrive-cansimple-0.5.6.dbc"}


def upstream_dbc(fw: Firmware) -> cantools.database.can.Database:
    path = importlib.resources.files("odrive_can") / "dbc" / DBC_FILES[fw]
    db = cantools.database.load_string(path.read_text("utf-8"), database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    return db


DBC = {fw: upstream_dbc(fw) for fw in Firmware}


def base() -> dict[str, Any]:
    """The built-in dms-pitch-odrive profile as a TOML table (to change and load)."""
    return profile_table("dms-pitch-odrive")


def profile(**odrive_axis: Any) -> Any:
    """dms-pitch-odrive with its pitch drive's ``[odrive.axes.pitch]`` keys changed."""
    return profile_with("dms-pitch-odrive", "odrive", **odrive_axis)
