"""Faults injected into an emulated drive from the command line (``loader-rt plant
--protocol odrive|moteus|cia402 --drive-fault KIND@SECONDS``): test rigs and the
cross-process drive campaign (``tools/drive_campaign.py``) rehearse what a real drive
does. SECONDS count from the emulated drive's first sample.

KIND, by protocol (:data:`KINDS`):

- **odrive**: one of ODrive's axis-error names (``DRV_FAULT``, ``MOTOR_OVER_TEMP`` ...,
  checked against each axis's firmware): the drive raises that bit and disarms; or
  ``heartbeat-lost`` / ``estimates-lost``: from then on no Heartbeat, or no
  Get_Encoder_Estimates and Get_Torques (a cut wire, a drive reset to other rates);
- **moteus**: a fault code of register 0x00f, by number or name (``33``,
  ``motor-driver-fault``): the controller enters mode 1 with that code; or
  ``replies-lost``: it answers no query from then on;
- **cia402**: an EMCY error code (``0x2310``, any 0x1000-0xFFFF but 0x8130, the
  heartbeat consumer's own): the drive enters FAULT and sends that EMCY; or
  ``heartbeat-lost`` / ``tpdo-lost``: no heartbeat, or no TPDO, from then on.

One :class:`DriveFault` serves every emulated drive: its :meth:`DriveFault.silence`
is each node's silence hook (the protocol's key of the frame dropped: the ODrive's
command, the CANopen COB-ID, none for moteus), :meth:`DriveFault.after_sample` raises
the error once through the node's ``fail(axis, code)``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from loader_rt.cia402.objects import HEARTBEAT_BASE
from loader_rt.config import Profile
from loader_rt.errors import ConfigError
from loader_rt.messages import Axis
from loader_rt.moteus.protocol import FAULTS as MOTEUS_FAULTS
from loader_rt.odrive import protocol as odrive
from loader_rt.odrive.config import odrive_config
from loader_rt.plant.sensor import split_timed

__all__ = ["KINDS", "DriveFault", "FaultKinds", "parse_drive_fault"]


class Faultable(Protocol):
    """What a fault needs of an emulated drive node."""

    def plant_time(self, now_s: float) -> float: ...

    def fail(self, axis: Axis, code: int) -> None: ...


@dataclass(frozen=True)
class FaultKinds:
    """One protocol's injectable faults."""

    losses: Mapping[str, Callable[[Any], bool]]
    """Message-loss kinds: which outgoing frame (the node's silence key) each drops."""
    error: Callable[[str], int | None]
    """An error kind's code (the node's ``fail`` argument); None if not one."""
    hint: str
    """What KIND may be, for the one-line refusal."""
    check: Callable[[str, Profile, Axis], str | None] = lambda kind, profile, axis: None
    """Why ``kind`` does not apply to ``axis`` of ``profile`` (None: it does)."""


_ODRIVE_ERRORS = {name: bit for names in odrive.AXIS_ERRORS.values()
                  for bit, name in names.items()}


def _odrive_check(kind: str, profile: Profile, axis: Axis) -> str | None:
    firmware = odrive_config(profile).axes[axis].firmware
    if kind in _ODRIVE_ERRORS and kind not in odrive.AXIS_ERRORS[firmware].values():
        return f"not an axis error of ODrive firmware {firmware.value} (axis {axis.label})"
    return None


def _odrive_bit(kind: str) -> int | None:
    return _ODRIVE_ERRORS.get(kind)


_MOTEUS_NAMES = {name.replace(" ", "-"): code for code, name in MOTEUS_FAULTS.items()}


def _moteus_code(kind: str) -> int | None:
    if kind.isdigit() and int(kind) in MOTEUS_FAULTS:
        return int(kind)
    return _MOTEUS_NAMES.get(kind)


HEARTBEAT_LOST_EMCY = 0x8130


def _emcy_code(kind: str) -> int | None:
    try:
        code = int(kind, 16) if kind.lower().startswith("0x") else None
    except ValueError:
        return None
    if code is None or not 0x1000 <= code <= 0xFFFF or code == HEARTBEAT_LOST_EMCY:
        return None
    return code


_TPDO_BASES = frozenset({0x180, 0x280, 0x380, 0x480})
"""The four default TPDO COB-ID bases (CiA 301's pre-defined connection set)."""


def _is_tpdo(cob_id: Any) -> bool:
    return isinstance(cob_id, int) and cob_id & ~0x7F in _TPDO_BASES


KINDS: Mapping[str, FaultKinds] = {
    "odrive": FaultKinds(
        losses={"heartbeat-lost": lambda cmd: cmd == odrive.Cmd.HEARTBEAT,
                "estimates-lost": lambda cmd: cmd in (odrive.Cmd.GET_ENCODER_ESTIMATES,
                                                      odrive.Cmd.GET_TORQUES)},
        error=_odrive_bit,
        hint="an ODrive axis error (DRV_FAULT, MOTOR_OVER_TEMP ...) or one of "
             "heartbeat-lost, estimates-lost",
        check=_odrive_check),
    "moteus": FaultKinds(
        losses={"replies-lost": lambda _key: True},
        error=_moteus_code,
        hint="a moteus fault code, by number or name (" + ", ".join(
            f"{code} {name}" for name, code in list(_MOTEUS_NAMES.items())[:3])
             + " ...), or replies-lost"),
    "cia402": FaultKinds(
        losses={"heartbeat-lost": lambda cob_id: isinstance(cob_id, int)
                and cob_id & ~0x7F == HEARTBEAT_BASE,
                "tpdo-lost": _is_tpdo},
        error=_emcy_code,
        hint="an EMCY error code 0x1000-0xFFFF (0x2310, 0x4310 ...; not 0x8130, the "
             "heartbeat consumer's) or one of heartbeat-lost, tpdo-lost"),
}
"""The emulated drives' fault kinds, by protocol (module docstring)."""


class _Known:
    """The kinds of one protocol, as a container for :func:`split_timed`."""

    def __init__(self, kinds: FaultKinds) -> None:
        self.kinds = kinds

    def __contains__(self, kind: object) -> bool:
        return isinstance(kind, str) and (kind in self.kinds.losses
                                          or self.kinds.error(kind) is not None)


@dataclass
class DriveFault:
    """One injected fault (see the module docstring), bound to a node by :meth:`bind`."""

    protocol: str
    kind: str
    at_s: float
    _node: Faultable | None = field(default=None, repr=False)
    _raised: bool = field(default=False, repr=False)
    _axes: tuple[Axis, ...] = field(default=(), repr=False)

    @property
    def kinds(self) -> FaultKinds:
        return KINDS[self.protocol]

    def check(self, profile: Profile, axes: Iterable[Axis]) -> None:
        """Refuse (one line, before anything opens) a kind that does not apply to one
        of ``axes`` (an ODrive error name of the other firmware)."""
        for ax in axes:
            why = self.kinds.check(self.kind, profile, ax)
            if why is not None:
                raise ConfigError(f"--drive-fault {self.kind}: {why}")

    def bind(self, node: Faultable, axes: Iterable[Axis]) -> None:
        """Arm the fault on ``node`` (its ``axes``; :meth:`check` them first)."""
        self._node, self._axes = node, tuple(axes)

    def _due(self, now_s: float) -> bool:
        return self._node is not None and self._node.plant_time(now_s) >= self.at_s - 1e-12

    def silence(self, now_s: float, _axis: Axis, key: Any = None) -> bool:
        """The node's silence hook: drop the frames of a loss kind once it is due."""
        lost = self.kinds.losses.get(self.kind)
        return lost is not None and lost(key) and self._due(now_s)

    def after_sample(self, now_s: float) -> None:
        """Raise the error once, at the first sample at or after ``at_s``."""
        code = self.kinds.error(self.kind)
        if code is None or self._raised or not self._due(now_s):
            return
        assert self._node is not None
        for ax in self._axes:
            self._node.fail(ax, code)
        self._raised = True


def parse_drive_fault(spec: str, protocol: str = "odrive") -> DriveFault:
    """``KIND@SECONDS`` for ``protocol`` (``DRV_FAULT@2``, ``33@8``, ``0x2310@8``,
    ``heartbeat-lost@1.5``); a one-line ConfigError otherwise."""
    if protocol not in KINDS:
        raise ConfigError(f"--drive-fault needs an emulated drive (--protocol "
                          f"{', '.join(KINDS)}); the DBC loader's is --sensor-fault")
    kinds = KINDS[protocol]
    kind, at_s = split_timed(spec, "--drive-fault", _Known(kinds), kinds.hint)
    return DriveFault(protocol, kind, at_s)
