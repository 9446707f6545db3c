"""The charging station: contacts on the floor the MiR docks onto, charging with a soft-started
current when enabled and a robot is on them; deterministic in step(dt_s)."""
from __future__ import annotations

import threading
from dataclasses import dataclass
from enum import IntEnum

from floorloop.sim_bridge.stations.registers import CHARGE_ENABLE_COIL, CHARGER_TYPE, fault_named, u32


class ChargerState(IntEnum):
    IDLE = 0
    ROBOT_PRESENT = 1
    CHARGING = 2
    FAULT = 3


class ChargerFault(IntEnum):
    NONE = 0
    GROUND_FAULT = 1
    OVERTEMPERATURE = 2


@dataclass(frozen=True)
class ChargerSpec:
    charge_voltage_v: float = 28.8  # the MiR's 24 V lead-acid/li-ion pack while charging
    max_current_a: float = 35.0
    current_slew_a_s: float = 10.0  # soft start: the current ramps, it does not jump


class ChargingStation:
    """Contacts on the floor the MiR docks onto; charges when enabled and a robot is on them."""
    coil_count = 2
    discrete_input_count = 4
    holding_register_count = 1
    input_register_count = 6
    device_type = CHARGER_TYPE

    # 26.4 A: the charger current sim_bridge/mir/base.py charges its battery with
    def __init__(self, spec: ChargerSpec = ChargerSpec(), current_limit_a: float = 26.4):
        self.spec = spec
        self._lock = threading.RLock()
        self.robot_on_contacts = False
        self.enabled = False
        self.current_limit_a = current_limit_a
        self.current_a = 0.0
        self.delivered_charge_c = 0.0
        self.fault_code = ChargerFault.NONE
        self.reset_requested = False  # the command coil, until the next scan

    def set_robot_on_contacts(self, on_contacts: bool) -> None:
        with self._lock:
            self.robot_on_contacts = on_contacts
            if not on_contacts:
                self.current_a = 0.0  # contacts open: nothing flows

    def fault(self, name: str) -> None:
        with self._lock:
            self.fault_code = fault_named(ChargerFault, name)
            self.current_a = 0.0

    def enable(self, enabled: bool) -> None:
        with self._lock:
            self.enabled = enabled

    def reset_fault(self) -> None:
        with self._lock:
            self.fault_code = ChargerFault.NONE

    @property
    def state(self) -> ChargerState:
        if self.fault_code != ChargerFault.NONE:
            return ChargerState.FAULT
        if self.current_a > 0:
            return ChargerState.CHARGING
        return ChargerState.ROBOT_PRESENT if self.robot_on_contacts else ChargerState.IDLE

    @property
    def voltage_v(self) -> float:
        return self.spec.charge_voltage_v if self.current_a > 0 else 0.0

    def step(self, dt_s: float) -> None:
        with self._lock:
            if self.reset_requested:
                self.reset_requested = False
                self.reset_fault()
            if self.enabled and self.robot_on_contacts and self.fault_code == ChargerFault.NONE:
                self.current_a = min(self.current_limit_a, self.current_a + self.spec.current_slew_a_s * dt_s)
            else:
                self.current_a = 0.0
            self.delivered_charge_c += self.current_a * dt_s

    # --- registers ----------------------------------------------------------------------------
    def coils(self) -> list[bool]:
        with self._lock:
            return [self.enabled, self.reset_requested]

    def discrete_inputs(self) -> list[bool]:
        with self._lock:
            return [self.robot_on_contacts, self.state == ChargerState.CHARGING,
                    self.state == ChargerState.FAULT, self.enabled]

    def input_registers(self) -> list[int]:
        with self._lock:
            return [int(self.state), int(self.fault_code), round(self.current_a * 100),
                    round(self.voltage_v * 100), *u32(int(self.delivered_charge_c / 3.6))]

    def holding_registers(self) -> list[int]:
        with self._lock:
            return [round(self.current_limit_a * 100)]

    def write_coil(self, address: int, value: bool) -> None:
        with self._lock:
            if address == CHARGE_ENABLE_COIL:
                self.enable(value)
            else:
                self.reset_requested = value

    def write_holding_register(self, address: int, value: int) -> None:
        if not 1 <= value <= round(self.spec.max_current_a * 100):
            raise ValueError(f"current limit {value} x 0.01 A")
        with self._lock:
            self.current_limit_a = value / 100

    def state_dict(self) -> dict:
        with self._lock:
            return {"state": self.state.name, "fault": self.fault_code.name, "enabled": self.enabled,
                    "robot_on_contacts": self.robot_on_contacts, "current_a": self.current_a,
                    "current_limit_a": self.current_limit_a, "voltage_v": self.voltage_v,
                    "delivered_charge_c": self.delivered_charge_c}
