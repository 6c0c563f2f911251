"""ODrive's own CANSimple DBCs, as shipped in the odrive-can package (the upstream
other end of the ODrive tests), loaded once by cantools."""

from __future__ import annotations

import importlib.resources

import cantools

from loader_rt.odrive.protocol import Firmware

DBC_FILES = {Firmware.V0_6: "odrive-cansimple-0.6.10.dbc",
             Firmware.V0_5: "odrive-cansimple-0.5.6.dbc"}


def upstream_dbc(fw: Firmware) -> cantools.database.can.Database:
    path = importlib.resources.files("odrive_can") / "dbc" / DBC_FILES[fw]
    db = cantools.database.load_string(path.read_text("utf-8"), database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    return db


DBC = {fw: upstream_dbc(fw) for fw in Firmware}
