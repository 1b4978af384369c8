"""The nRF51's power switch: the bootloader commands cflib's ``PowerSwitch`` sends, and what
they do to the drone.

After crazyflie2-nrf-firmware: ``src/main.c`` (``handleBootloaderCmd``: a packet
``[0xF3-ish header, 0xFE, command, …]`` of more than 2 bytes, unicast or broadcast), ``src/esb.c``
(such packets are acked at once and always queued, outside the safelink toggles) and ``src/pm.c``
(the power states ``pmAllOff < pmSysOff < … < pmSysRunning``). The commands never reach the
STM32: crazyflie-firmware ``src/hal/src/syslink.c`` only sees what the nRF forwards, and a
restarted STM32 starts from scratch (RAM parameters, log blocks, tick count 0).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

__all__ = ["CMD_ALLOFF", "CMD_GETVBAT", "CMD_LED_OFF", "CMD_LED_ON", "CMD_RESET",
           "CMD_RESET_INIT", "CMD_SYSOFF", "CMD_SYSON", "BootloaderCommands", "Outcome",
           "PowerState", "PowerSwitchable", "is_bootloader_command"]

BOOTLOADER_MARK = 0xFE
"""Second byte of a bootloader command (after a port 15 / channel 3 header)."""

CMD_ALLOFF = 0x01
CMD_SYSOFF = 0x02
CMD_SYSON = 0x03
CMD_GETVBAT = 0x04
CMD_LED_ON = 0x05
CMD_LED_OFF = 0x06
CMD_RESET = 0xF0
CMD_RESET_INIT = 0xFF
"""``BOOTLOADER_CMD_*`` of ``main.c`` (the same values as cflib ``utils/power_switch.py``)."""


class PowerState(Enum):
    """What of the drone is powered, as the nRF's ``pm.c`` sets it."""

    RUNNING = "running"
    """``pmSysRunning``: STM32 and decks on (the normal state)."""
    SYS_OFF = "sys_off"
    """``pmSysOff``: STM32 and decks unpowered; the nRF radio still acks (empty ACKs)."""
    ALL_OFF = "all_off"
    """``pmAllOff``: the nRF itself is in system-off; silent until the power button."""
    BOOTLOADER = "bootloader"
    """Reset into the bootloader (``GPREGRET`` bit 0x40): not emulated, the drone is silent."""


@runtime_checkable
class PowerSwitchable(Protocol):
    """The drone as the nRF's power management drives it (``Firmware`` implements it)."""

    @property
    def power_state(self) -> PowerState: ...

    @property
    def battery_v(self) -> float:
        """Battery voltage (V), what the nRF measures for ``GETVBAT``."""
        ...

    def stm_power_off(self) -> None:
        """``pmSetState(pmSysOff)``."""
        ...

    def stm_power_on(self) -> None:
        """``pmSetState(pmSysRunning)``: boots the STM32 if it was off."""
        ...

    def all_off(self) -> None:
        """``pmSetState(pmAllOff)``: the whole drone off."""
        ...

    def system_reset(self, to_bootloader: bool) -> None:
        """``NVIC_SystemReset`` of the nRF: the drone restarts (into its firmware or the
        bootloader)."""
        ...


def is_bootloader_command(packet: bytes) -> bool:
    """True for a packet ``main.c`` hands to ``handleBootloaderCmd`` (header & 0xF3 == 0xF3,
    second byte 0xFE, more than 2 bytes)."""
    return len(packet) > 2 and packet[0] & 0xF3 == 0xF3 and packet[1] == BOOTLOADER_MARK


@dataclass(frozen=True)
class Outcome:
    """What one bootloader command left for the radio: a packet the nRF queues for the downlink
    (None: nothing), and whether the nRF restarted (its radio state is then lost)."""

    reply: bytes | None = None
    nrf_reset: bool = False


class BootloaderCommands:
    """``handleBootloaderCmd`` of one nRF; ``device_address`` stands for ``NRF_FICR->DEVICEADDR``
    (6 bytes, echoed in the RESET_INIT answer)."""

    def __init__(self, device_address: bytes) -> None:
        self.device_address = bytes(device_address[:6]).ljust(6, b"\0")
        self.reset_init = False
        """``resetInit``: a RESET is only obeyed after a RESET_INIT (until the nRF restarts)."""

    def handle(self, packet: bytes, drone: PowerSwitchable | None) -> Outcome:
        """Act on one bootloader command (see :func:`is_bootloader_command`); unknown commands,
        LED commands and a drone that cannot be switched (``None``) change nothing."""
        command = packet[2]
        if command == CMD_RESET_INIT:
            self.reset_init = True
            return Outcome(bytes([0xFF, BOOTLOADER_MARK, CMD_RESET_INIT]) + self.device_address)
        if drone is None:
            return Outcome()
        if command == CMD_RESET:
            # main.c: obeyed only after RESET_INIT and with exactly one argument byte;
            # argument 0 → bootloader (GPREGRET 0x40), anything else → firmware (0x20)
            if not self.reset_init or len(packet) != 4:
                return Outcome()
            self.reset_init = False
            drone.system_reset(to_bootloader=packet[3] == 0)
            return Outcome(nrf_reset=True)
        if command == CMD_ALLOFF:
            drone.all_off()
        elif command == CMD_SYSOFF:
            drone.stm_power_off()
        elif command == CMD_SYSON:
            drone.stm_power_on()
        elif command == CMD_GETVBAT:
            return Outcome(bytes([0xFF, BOOTLOADER_MARK, CMD_GETVBAT])
                           + struct.pack("<f", drone.battery_v))
        return Outcome()
