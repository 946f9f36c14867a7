"""MAVLink EVENT (id 410), which pymavlink 2.4's generated dialects lack.

PX4 reports arming-check failures and failsafes as events (the libevents protocol over
MAVLink, https://mavlink.io/en/services/events.html), not as STATUSTEXT. The message layout
is that of MAVLink's common.xml: wire order id (uint32), event_time_boot_ms (uint32),
sequence (uint16), destination_component, destination_system, log_levels (uint8 each),
arguments (uint8[40]); 53 bytes, CRC extra 160. ``log_levels``: internal level in the high
4 bits, external level in the low 4 (Emergency 0 .. Debug 7, as MAV_SEVERITY).
:func:`register` adds it to pymavlink's message map so the parser decodes it.
"""

# pymavlink reads these class attributes (lists) as its generated message classes have them
# ruff: noqa: RUF012
from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["MAVLINK_MSG_ID_EVENT", "EventMessage", "register"]

MAVLINK_MSG_ID_EVENT = 410


class EventMessage(mavlink.MAVLink_message):
    """One EVENT; fields in the order of the message definition (not the wire order)."""

    id = MAVLINK_MSG_ID_EVENT
    msgname = "EVENT"
    fieldnames = ["destination_component", "destination_system", "id", "event_time_boot_ms",
                  "sequence", "log_levels", "arguments"]
    ordered_fieldnames = ["id", "event_time_boot_ms", "sequence", "destination_component",
                          "destination_system", "log_levels", "arguments"]
    fieldtypes = ["uint8_t", "uint8_t", "uint32_t", "uint32_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict[str, str] = {}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {"event_time_boot_ms": "ms"}
    native_format = bytearray(b"<IIHBBBB")
    orders = [3, 4, 0, 1, 2, 5, 6]
    lengths = [1, 1, 1, 1, 1, 1, 1]  # arguments unpack as one 40-byte string
    array_lengths = [0, 0, 0, 0, 0, 0, 40]
    crc_extra = 160
    unpacker = struct.Struct("<IIHBBB40s")
    instance_field = None
    instance_offset = -1

    def __init__(self, destination_component: int, destination_system: int, id: int,
                 event_time_boot_ms: int, sequence: int, log_levels: int, arguments: Any) -> None:
        mavlink.MAVLink_message.__init__(self, MAVLINK_MSG_ID_EVENT, "EVENT")
        self._fieldnames = EventMessage.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.destination_component = destination_component
        self.destination_system = destination_system
        self.id = id
        self.event_time_boot_ms = event_time_boot_ms
        self.sequence = sequence
        self.log_levels = log_levels
        self.arguments = bytes(arguments)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.id, self.event_time_boot_ms, self.sequence,
                                     self.destination_component, self.destination_system,
                                     self.log_levels, self.arguments[:40].ljust(40, b"\x00"))
        return bytes(self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1))


def register() -> None:
    """Let pymavlink's parser decode EVENT (idempotent; keeps a generated class if present)."""
    mavlink.mavlink_map.setdefault(MAVLINK_MSG_ID_EVENT, EventMessage)
