"""Registers the two Modbus alarm types (entry point ``modbus``)."""

from __future__ import annotations

from dropwatch.api import Registration, hookimpl

from .client import ModbusClientAlarm, ModbusClientSettings
from .server import ModbusServerAlarm, ModbusServerSettings


@hookimpl
def dropwatch_alarms():
    yield Registration("modbus_server", ModbusServerAlarm, ModbusServerSettings,
                       "Serve status, alarms and the last measurement as a Modbus TCP server "
                       "a PLC polls.")
    yield Registration("modbus_client", ModbusClientAlarm, ModbusClientSettings,
                       "Write alarms and corrections into a PLC's coils and holding registers "
                       "(Modbus TCP client).")
